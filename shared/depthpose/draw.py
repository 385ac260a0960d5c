"""Pictures of depth frames: colour-mapped depth, skeletons and labelled points, PNG files.

Images are (H, W, 3) uint8 RGB arrays.  Overlays take pixel coordinates ``(u, v)`` of
the *depth image* (as from :meth:`depthpose.camera.Intrinsics.project`) and a
``scale``, the factor by which the picture was enlarged with :func:`upscale`, so the
same coordinates serve any picture size.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import matplotlib
import numpy as np

from depthpose.skeleton import BONES, JOINT_NAMES

#: Colours of the body's left side, right side and centre line (RGB).  Every overlay
#: is drawn over a black outline, so it stands out on any colour of the depth map.
LEFT_COLOR = (255, 64, 255)  # magenta
RIGHT_COLOR = (64, 255, 64)  # green
CENTRE_COLOR = (255, 255, 255)  # white
OUTLINE_COLOR = (0, 0, 0)
NO_READING_COLOR = (0, 0, 0)

_SHIFT = 4  # cv2 sub-pixel drawing: coordinates in 1/16 pixel


def depth_to_rgb(
    depth_mm: np.ndarray, *, near_mm: float | None = None, far_mm: float | None = None, colormap: str = "turbo"
) -> np.ndarray:
    """Colour-map a depth image: near is red, far is blue, no reading is black.

    Parameters
    ----------
    depth_mm : (H, W) uint16
        Millimetres, 0 = no reading.
    near_mm, far_mm : float, optional
        Depths mapped to the two ends of the colour map; by default the 1st and 99th
        percentiles of the valid readings.
    colormap : str
        A matplotlib colour map name.

    Returns
    -------
    (H, W, 3) uint8
    """
    depth_mm = np.asarray(depth_mm)
    if depth_mm.ndim != 2 or depth_mm.dtype != np.uint16:
        raise ValueError(f"`depth_mm` must be (H, W) uint16 millimetres, got {depth_mm.shape} {depth_mm.dtype}")
    valid = depth_mm > 0
    readings = depth_mm[valid].astype(np.float64)
    if near_mm is None:
        near_mm = float(np.percentile(readings, 1)) if readings.size else 0.0
    if far_mm is None:
        far_mm = float(np.percentile(readings, 99)) if readings.size else 1.0
    if not far_mm > near_mm:
        far_mm = near_mm + 1.0  # a flat image: one colour
    # The dark ends of the map are left out, so no depth looks like "no reading".
    lut = (matplotlib.colormaps[colormap](np.linspace(0.9, 0.1, 256))[:, :3] * 255).round().astype(np.uint8)
    level = np.clip((depth_mm.astype(np.float64) - near_mm) / (far_mm - near_mm), 0.0, 1.0)
    rgb = lut[np.rint(level * 255).astype(np.intp)]
    rgb[~valid] = NO_READING_COLOR
    return rgb


def upscale(image: np.ndarray, factor: int) -> np.ndarray:
    """Enlarge an image by an integer factor, each pixel becoming a factor x factor block."""
    if int(factor) != factor or factor < 1:
        raise ValueError(f"`factor` must be a positive integer, got {factor!r}")
    factor = int(factor)
    return np.repeat(np.repeat(image, factor, axis=0), factor, axis=1)


def _to_picture(points_px: np.ndarray, scale: float) -> np.ndarray:
    """Depth-image pixel coordinates -> cv2 fixed-point picture coordinates.

    Pixel centres are at integers, so pixel ``u`` covers ``[u - 0.5, u + 0.5)`` and its
    centre lands at ``(u + 0.5) * scale - 0.5`` in a picture enlarged ``scale`` times.
    """
    picture = (np.asarray(points_px, dtype=np.float64) + 0.5) * scale - 0.5
    return np.rint(picture * (1 << _SHIFT)).astype(np.int64)


def _check_image(image: np.ndarray) -> None:
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or not image.flags.c_contiguous:
        raise ValueError(f"`image` must be a C-contiguous (H, W, 3) uint8 RGB array, got {image.shape} {image.dtype}")


def joint_color(name: str) -> tuple[int, int, int]:
    """The colour of a joint (or of the bone ending in it) by the side of the body."""
    if name.endswith("Left"):
        return LEFT_COLOR
    if name.endswith("Right"):
        return RIGHT_COLOR
    return CENTRE_COLOR


def draw_skeleton(
    image: np.ndarray,
    joints_px: np.ndarray,
    *,
    scale: float = 1.0,
    visible: np.ndarray | None = None,
    bones=BONES,
    names=JOINT_NAMES,
    thickness: int = 2,
    radius: int = 4,
) -> np.ndarray:
    """Draw bones and joints on ``image`` (in place), left and right in different colours.

    Parameters
    ----------
    image : (H, W, 3) uint8
        RGB picture, drawn on in place and returned.
    joints_px : (J, 2) float
        Joint positions ``(u, v)`` in depth-image pixels; NaN joints are not drawn.
    scale : float
        The factor by which ``image`` is larger than the depth image.
    visible : (J,) bool, optional
        Only these joints (and bones between two of them) are drawn.
    bones : sequence of (parent, child)
        Joint index pairs; default the 20-joint chain.
    names : sequence of str
        Joint names, for the colour of each joint and of the bone ending in it.
    thickness, radius : int
        Line width and joint radius in picture pixels.

    Returns
    -------
    image
    """
    _check_image(image)
    joints_px = np.asarray(joints_px, dtype=np.float64)
    if joints_px.ndim != 2 or joints_px.shape[1] != 2 or len(joints_px) != len(names):
        raise ValueError(f"`joints_px` must be ({len(names)}, 2), got {joints_px.shape}")
    show = np.all(np.isfinite(joints_px), axis=1)
    if visible is not None:
        show &= np.asarray(visible, dtype=bool)
    picture = _to_picture(np.where(np.isfinite(joints_px), joints_px, 0.0), scale)
    for pass_color, extra in ((None, 2), ("side", 0)):  # outline first, colour on top
        for parent, child in bones:
            if show[parent] and show[child]:
                color = OUTLINE_COLOR if pass_color is None else joint_color(names[child])
                cv2.line(
                    image, tuple(picture[parent]), tuple(picture[child]), color, thickness + extra, cv2.LINE_AA, _SHIFT
                )
        for j in np.flatnonzero(show):
            color = OUTLINE_COLOR if pass_color is None else joint_color(names[j])
            cv2.circle(image, tuple(picture[j]), (radius + extra // 2) << _SHIFT, color, -1, cv2.LINE_AA, _SHIFT)
    return image


def draw_points(
    image: np.ndarray,
    points_px: np.ndarray,
    *,
    labels=None,
    scale: float = 1.0,
    color: tuple[int, int, int] = (255, 255, 0),
    radius: int = 5,
    font_scale: float = 0.45,
) -> np.ndarray:
    """Draw labelled markers on ``image`` (in place), e.g. geodesic extrema or joints.

    Parameters
    ----------
    image : (H, W, 3) uint8
        RGB picture, drawn on in place and returned.
    points_px : (n, 2) float
        Positions ``(u, v)`` in depth-image pixels; NaN points are skipped.
    labels : sequence of str, optional
        One label per point, written to the upper right of it.
    scale : float
        The factor by which ``image`` is larger than the depth image.
    color : (3,) int
        RGB colour of markers and labels.
    radius : int
        Marker radius in picture pixels.
    font_scale : float
        cv2 font scale of the labels.

    Returns
    -------
    image
    """
    _check_image(image)
    points_px = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
    if labels is not None and len(labels) != len(points_px):
        raise ValueError(f"`labels` must have one entry per point ({len(points_px)}), got {len(labels)}")
    picture = _to_picture(np.where(np.isfinite(points_px), points_px, 0.0), scale)
    for k in np.flatnonzero(np.all(np.isfinite(points_px), axis=1)):
        centre = tuple(picture[k])
        cv2.circle(image, centre, (radius + 1) << _SHIFT, OUTLINE_COLOR, 3, cv2.LINE_AA, _SHIFT)
        cv2.circle(image, centre, radius << _SHIFT, color, 2, cv2.LINE_AA, _SHIFT)
        if labels is not None:
            org = (int(picture[k, 0] >> _SHIFT) + radius + 2, int(picture[k, 1] >> _SHIFT) - radius - 2)
            draw_text(image, str(labels[k]), org, color=color, font_scale=font_scale)
    return image


def draw_text(
    image: np.ndarray,
    text: str,
    org: tuple[int, int] = (6, 18),
    *,
    color: tuple[int, int, int] = (255, 255, 255),
    font_scale: float = 0.5,
) -> np.ndarray:
    """Write ``text`` on a black box, its baseline starting at picture pixel ``org``, in place."""
    _check_image(image)
    x, y = int(org[0]), int(org[1])
    (width, height), baseline = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font_scale, 1)
    cv2.rectangle(image, (x - 2, y - height - 2), (x + width + 1, y + baseline), OUTLINE_COLOR, -1)
    cv2.putText(image, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, font_scale, color, 1, cv2.LINE_AA)
    return image


def save_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write an RGB image as PNG; raises OSError when it cannot be written."""
    _check_image(image)
    path = Path(path)
    ok, data = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    path.write_bytes(data.tobytes())
    return path
