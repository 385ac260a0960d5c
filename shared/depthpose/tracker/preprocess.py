"""Preparation of a depth frame: the body's pixels and their 3D points (paper Sect. 2).

Strategy, per frame (each step one pass of a numba kernel over the image):

1. optional block downsampling of depth and background by an integer factor;
2. foreground: readings inside the valid range that the background model does not explain;
3. contour removal: foreground pixels on the silhouette or at a depth jump are deleted,
   because depth cameras report "flying" pixels (mixtures of the near and far surface) there;
4. a 3x3 median filter of the depth over the remaining body pixels;
5. back-projection to camera-frame metres (:mod:`depthpose.camera`), centroid, point count.

References
----------
M. Baak, M. Mueller, G. Bharaj, H.-P. Seidel, C. Theobalt, "A Data-Driven Approach for
Real-Time Full Body Pose Reconstruction from a Depth Camera", ICCV 2011, Sect. 2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from depthpose._jit import njit
from depthpose.camera import Intrinsics


@dataclass(frozen=True, slots=True)
class PrepParams:
    """Parameters of :func:`prepare_frame`, all in one place.

    The default values suit the SR4000 at 176x144 and the Kinect v1 at 640x480 or 320x240,
    with a person 1 to 5 m away.
    """

    #: Readings nearer or farther than this are no data (metres).  Kinect v1 measures from
    #: about 0.4 m, the SR4000 up to 5 m (unambiguous range); 6 m keeps a whole room.
    min_depth_m: float = 0.3
    max_depth_m: float = 6.0
    #: A reading is foreground when the background has no reading there, or when it is nearer
    #: than the background by more than this (metres).  Above the sensor noise of a difference
    #: of two readings (Kinect v1 at 3 m: quantisation step ~2.5 cm, noise sigma ~1.5 cm; SR4000
    #: ~1 cm), so a static wall or floor does not flicker into the foreground; below the height
    #: of a foot above the floor seen at a grazing angle (8-10 cm and more), so feet stay.
    background_threshold_m: float = 0.06
    #: Contour removal: a foreground pixel is deleted when any 8-neighbour is not foreground
    #: (pixels on the image border count as contour) or is NEARER by more than this (metres):
    #: the pixel then lies on the far side of a depth edge, where a time-of-flight pixel
    #: mixes both surfaces.  A flying pixel between an arm and the torso behind it is farther
    #: than the arm by more than 10 cm or lies within 10 cm of the arm; a surface slanted by
    #: 75 degrees at 3 m and 176x144 steps by ~5 cm per pixel, so real surfaces are kept.
    #: The near side of an edge stays: deleting it too (the paper's wording) strips an arm held
    #: in front of the chest, 3-4 pixels wide at 3 m on the SR4000, down to nothing.
    contour_jump_m: float = 0.10
    #: Dropouts inside the body: a pixel without a reading whose 8-neighbourhood holds at
    #: least this many foreground pixels becomes foreground with their lower median depth
    #: (otherwise each dropout would punch a 3x3 hole through contour removal).
    fill_min_neighbours: int = 5
    #: Integer block size of the optional downsampling (1 = off).  Each output pixel is the
    #: lower median of the valid readings of its block (the mean of the two middle readings
    #: would invent a depth between two surfaces at an edge; the lower median is always one of
    #: the readings, the nearer one when a block holds two); 0 when the block has none.
    #: Kinect v1 640x480 -> 2: 320x240, 4: 160x120.  Intrinsics follow
    #: :meth:`Intrinsics.scaled` with factor ``1 / downsample`` (block centres).
    downsample: int = 1
    #: Bounded cost at any distance (:class:`~depthpose.tracker.tracker.FeatureExtractor`): the
    #: block size grows beyond ``downsample`` while the body would have more points than this at
    #: the working resolution (0: the block size stays ``downsample``).  A person close to the
    #: sensor covers many more pixels (640x480 Kinect: ~93,000 at 1 m, ~20,500 at 2.5 m), and
    #: every stage after the preparation costs by the number of points; 6,000 leaves the
    #: resolutions of the benchmarks alone (UTD-MHAD at 320x240: ~4,600; 640x480 at 2.5 m, 2x2:
    #: ~5,100; the SR4000 at 3 m: ~1,500).
    max_points: int = 6000
    #: Fewer body points than this after preparation is "no person" (an explicit state).  A
    #: person 5 m away at 88x72 (the smallest resolution in use) still covers ~250 pixels;
    #: speckle left by a poor background model is far smaller.
    min_points: int = 100
    #: A camera tilted by at least this from level (pitch and roll together, degrees, from the
    #: floor in the background frame: :func:`depthpose.tracker.floor.estimate_floor`) is levelled
    #: by the features stage (:class:`depthpose.tracker.floor.LevelView`); ``inf``: never.
    #: Below it the paper's level camera is assumed (a camera set up level is a degree or so off).
    level_min_tilt_deg: float = 2.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_depth_m < self.max_depth_m:
            raise ValueError(
                f"`min_depth_m`, `max_depth_m` must satisfy 0 <= min < max, got {self.min_depth_m}, {self.max_depth_m}"
            )
        for name in ("background_threshold_m", "contour_jump_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"`{name}` must be a positive number of metres, got {value!r}")
        if int(self.downsample) != self.downsample or self.downsample < 1:
            raise ValueError(f"`downsample` must be an integer >= 1, got {self.downsample!r}")
        if self.min_points < 1:
            raise ValueError(f"`min_points` must be >= 1, got {self.min_points!r}")
        if not self.level_min_tilt_deg >= 0.0:
            raise ValueError(f"`level_min_tilt_deg` must be >= 0 degrees (inf: never), got {self.level_min_tilt_deg!r}")
        if int(self.max_points) != self.max_points or self.max_points < 0:
            raise ValueError(f"`max_points` must be an integer >= 0 (0: no bound), got {self.max_points!r}")

    def check_image(self, shape: tuple[int, ...]) -> None:
        """Raise ValueError unless ``downsample`` divides an image of ``shape`` (H, W)."""
        base = int(self.downsample)
        if shape[0] % base or shape[1] % base:
            raise ValueError(f"`params.downsample` ({base}) must divide the image size {tuple(shape)}")


@dataclass(frozen=True, slots=True)
class PreparedFrame:
    """The body of one frame after preparation, at the working resolution.

    ``points[mask]``, ``cloud`` and ``pixels`` list the body pixels in row-major order, the
    node order of :func:`depthpose.tracker.graph.pixel_graph`.
    """

    mask: np.ndarray  # (H, W) bool, final body pixels
    depth_m: np.ndarray  # (H, W) float32, median-filtered depth in metres, 0 off the mask
    points: np.ndarray  # (H, W, 3) float32, camera-frame metres, 0 off the mask
    cloud: np.ndarray  # (n, 3) float32, points[mask]
    pixels: np.ndarray  # (n, 2) int32, (row, col) of each cloud point
    intrinsics: Intrinsics  # of the working resolution (after downsampling)
    centroid: np.ndarray  # (3,) float64, mean of the cloud; NaN when the frame is empty
    n_points: int
    has_person: bool  # n_points >= PrepParams.min_points

    def restricted_to(self, body: np.ndarray) -> PreparedFrame:
        """The frame with only the pixels of ``body`` (a subset of ``mask``) on the body: the
        person without the second person or object that the body graph drops
        (:attr:`depthpose.tracker.graph.BodyGraph.elsewhere`).  ``has_person`` stays as it was."""
        keep = body[self.mask]
        cloud = self.cloud[keep]
        off = ~body
        depth_m, points = self.depth_m.copy(), self.points.copy()
        depth_m[off] = 0.0
        points[off] = 0.0
        return PreparedFrame(
            mask=body.copy(),
            depth_m=depth_m,
            points=points,
            cloud=cloud,
            pixels=self.pixels[keep],
            intrinsics=self.intrinsics,
            centroid=cloud.mean(axis=0, dtype=np.float64) if len(cloud) else np.full(3, np.nan),
            n_points=len(cloud),
            has_person=self.has_person,
        )


def downsample_depth(depth_mm: np.ndarray, factor: int) -> np.ndarray:
    """Block downsampling of a depth image: the lower median of each block's valid readings.

    Parameters
    ----------
    depth_mm : (H, W) uint16
        Millimetres, 0 = no reading; ``H`` and ``W`` multiples of ``factor``.
    factor : int
        Block size.

    Returns
    -------
    (H // factor, W // factor) uint16
    """
    depth_mm = _check_depth(depth_mm, "depth_mm", None)
    factor = int(factor)
    if factor < 1 or depth_mm.shape[0] % factor or depth_mm.shape[1] % factor:
        raise ValueError(f"`factor` must be >= 1 and divide the image size {depth_mm.shape}, got {factor}")
    if factor == 1:
        return depth_mm.copy()
    out = np.empty((depth_mm.shape[0] // factor, depth_mm.shape[1] // factor), dtype=np.uint16)
    _block_lower_median(depth_mm, factor, out)
    return out


def prepare_frame(
    depth_mm: np.ndarray,
    intrinsics: Intrinsics,
    background_mm: np.ndarray | None = None,
    *,
    params: PrepParams = PrepParams(),
    block: int | None = None,
) -> PreparedFrame:
    """Body pixels and camera-frame points of one depth frame (paper Sect. 2).

    Parameters
    ----------
    depth_mm : (H, W) uint16
        Depth in millimetres, 0 = no reading; ``(H, W) == intrinsics.shape``.
    intrinsics : Intrinsics
        The camera at the resolution of ``depth_mm``.
    background_mm : (H, W) uint16 or None
        The static background model, same units, at the camera's resolution or already at
        the working resolution (:func:`working_background`); None when the background is
        already removed (every valid reading is foreground).
    params : PrepParams
        Thresholds and options.
    block : int or None
        The block size of the downsampling, a multiple of ``params.downsample`` (None: that
        one).  A block beyond ``params.downsample`` need not divide the image: the last
        rows and columns that do not fill a block are left out.

    Returns
    -------
    PreparedFrame
        At the working resolution (``block``).  A frame without enough body points has
        ``has_person == False``; this is never an error.

    Examples
    --------
    >>> from depthpose.camera import SR4000
    >>> depth = np.zeros(SR4000.shape, np.uint16); depth[40:100, 70:100] = 2500
    >>> frame = prepare_frame(depth, SR4000)
    >>> frame.has_person, frame.n_points       # the silhouette's outer ring is removed
    (True, 1624)
    """
    if not isinstance(intrinsics, Intrinsics):
        raise TypeError(f"`intrinsics` must be a depthpose.camera.Intrinsics, got {type(intrinsics)!r}")
    depth_mm = _check_depth(depth_mm, "depth_mm", intrinsics.shape)
    camera_shape = depth_mm.shape
    k = _block_size(params, block, camera_shape)
    if background_mm is not None:
        background_mm = working_background(background_mm, camera_shape, k)
    if k > 1:
        whole = np.ascontiguousarray(_whole_blocks(depth_mm, k))
        depth_mm = np.empty((whole.shape[0] // k, whole.shape[1] // k), dtype=np.uint16)
        if background_mm is None:
            _block_lower_median(whole, k, depth_mm)
        else:
            _block_lower_median_before(
                whole, k, background_mm, int(round(params.background_threshold_m * 1000.0)), depth_mm
            )
        intrinsics = working_intrinsics(intrinsics, k)

    h, w = depth_mm.shape
    use_background = background_mm is not None
    if background_mm is None:
        background_mm = np.zeros((1, 1), dtype=np.uint16)  # not read by the kernel
    foreground = np.empty((h, w), dtype=np.bool_)
    # The kernels after this one visit only the foreground's bounding box, grown by a pixel
    # (a dropout on its border may be filled): on Kinect frames of one person, a tenth of the image.
    box = _foreground(
        depth_mm,
        background_mm,
        use_background,
        int(round(params.min_depth_m * 1000.0)),
        int(round(params.max_depth_m * 1000.0)),
        int(round(params.background_threshold_m * 1000.0)),
        foreground,
    )
    depth_mm = depth_mm.copy()
    _fill_dropouts(depth_mm, foreground, int(params.fill_min_neighbours), box)
    mask = np.zeros((h, w), dtype=np.bool_)
    _remove_contour(depth_mm, foreground, int(round(params.contour_jump_m * 1000.0)), box, mask)

    n = int(np.count_nonzero(mask))
    depth_m = np.zeros((h, w), dtype=np.float32)
    points = np.zeros((h, w, 3), dtype=np.float32)
    cloud = np.empty((n, 3), dtype=np.float32)
    pixels = np.empty((n, 2), dtype=np.int32)
    total = np.zeros(3, dtype=np.float64)
    _median_backproject(
        depth_mm,
        mask,
        box,
        intrinsics.fx,
        intrinsics.fy,
        intrinsics.cx,
        intrinsics.cy,
        depth_m,
        points,
        cloud,
        pixels,
        total,
    )
    centroid = total / n if n else np.full(3, np.nan)
    return PreparedFrame(
        mask=mask,
        depth_m=depth_m,
        points=points,
        cloud=cloud,
        pixels=pixels,
        intrinsics=intrinsics,
        centroid=centroid,
        n_points=n,
        has_person=n >= params.min_points,
    )


def working_intrinsics(intrinsics: Intrinsics, block: int) -> Intrinsics:
    """The camera of its image downsampled by ``block`` (block centres; a last row or column
    that does not fill a block is left out)."""
    if block == 1:
        return intrinsics
    scaled = intrinsics.scaled(1.0 / block)
    return Intrinsics(scaled.fx, scaled.fy, scaled.cx, scaled.cy, intrinsics.width // block, intrinsics.height // block)


def working_background(background_mm: np.ndarray, camera_shape: tuple[int, int], block: int) -> np.ndarray:
    """The background at the working resolution of a ``camera_shape`` image downsampled by
    ``block``: as it is when it is so already, else downsampled from the camera's resolution
    (the background is static: :class:`~depthpose.tracker.tracker.FeatureExtractor` keeps the
    result rather than downsampling it with every frame)."""
    working = (camera_shape[0] // block, camera_shape[1] // block)
    if block > 1 and isinstance(background_mm, np.ndarray) and background_mm.shape == working:
        return _check_depth(background_mm, "background_mm", working)
    background_mm = _check_depth(background_mm, "background_mm", camera_shape)
    return background_mm if block == 1 else downsample_depth(_whole_blocks(background_mm, block), block)


def _block_size(params: PrepParams, block: int | None, shape: tuple[int, int]) -> int:
    params.check_image(shape)
    base = int(params.downsample)
    if block is None:
        return base
    if int(block) != block or block < base or block % base:
        raise ValueError(f"`block` must be a multiple of `params.downsample` ({base}), got {block!r}")
    return int(block)


def _whole_blocks(depth_mm: np.ndarray, block: int) -> np.ndarray:
    """The image without the last rows and columns that do not fill a block."""
    h, w = depth_mm.shape
    return depth_mm[: h - h % block, : w - w % block]


def _check_depth(image, name: str, shape: tuple[int, int] | None) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.ndim != 2 or image.dtype != np.uint16:
        got = f"{image.shape} {image.dtype}" if isinstance(image, np.ndarray) else type(image).__name__
        raise ValueError(f"`{name}` must be an (H, W) uint16 image in millimetres, got {got}")
    if shape is not None and image.shape != shape:
        raise ValueError(f"`{name}` must have the camera's shape {shape}, got {image.shape}")
    return np.ascontiguousarray(image)


@njit(cache=True)
def _block_lower_median(depth, k, out):
    buf = np.empty(k * k, dtype=np.uint16)
    for r in range(out.shape[0]):
        for c in range(out.shape[1]):
            m = 0
            for i in range(r * k, r * k + k):
                for j in range(c * k, c * k + k):
                    if depth[i, j] != 0:
                        m = _insert_sorted(buf, m, depth[i, j])
            out[r, c] = buf[(m - 1) // 2] if m > 0 else 0


@njit(cache=True)
def _block_lower_median_before(depth, k, background, threshold_mm, out):
    """:func:`_block_lower_median` where a block can be foreground: a block whose nearest
    reading is not nearer than its background by more than ``threshold_mm`` cannot be (its
    lower median is no nearer), and gets that nearest reading instead, with no sort.  The
    preparation after it sees the same foreground, dropouts and depths (a non-foreground
    reading is never read but as "a reading"); a Kinect frame is mostly background."""
    buf = np.empty(k * k, dtype=np.uint16)
    for r in range(out.shape[0]):
        for c in range(out.shape[1]):
            b = np.int32(background[r, c])
            nearest = np.int32(65536)
            for i in range(r * k, r * k + k):
                for j in range(c * k, c * k + k):
                    d = np.int32(depth[i, j])
                    if d != 0 and d < nearest:
                        nearest = d
            if nearest == 65536:
                out[r, c] = 0
                continue
            if b != 0 and nearest + threshold_mm >= b:
                out[r, c] = nearest
                continue
            m = 0
            for i in range(r * k, r * k + k):
                for j in range(c * k, c * k + k):
                    if depth[i, j] != 0:
                        m = _insert_sorted(buf, m, depth[i, j])
            out[r, c] = buf[(m - 1) // 2]


@njit(cache=True, inline="always")
def _insert_sorted(buf, m, d):
    """Insert ``d`` into the ascending ``buf[:m]`` (insertion sort); returns the new count."""
    p = m
    while p > 0 and buf[p - 1] > d:
        buf[p] = buf[p - 1]
        p -= 1
    buf[p] = d
    return m + 1


@njit(cache=True)
def _foreground(depth, background, use_background, lo_mm, hi_mm, threshold_mm, out):
    """The foreground pixels into ``out``; returns their bounding box grown by one pixel
    (first row, end row, first column, end column; empty when there are none)."""
    h, w = depth.shape
    r0, r1, c0, c1 = h, 0, w, 0
    for r in range(h):
        for c in range(w):
            d = np.int32(depth[r, c])
            fg = lo_mm <= d <= hi_mm
            if fg and use_background:
                b = np.int32(background[r, c])
                fg = b == 0 or d + threshold_mm < b
            out[r, c] = fg
            if fg:
                r0, r1, c0, c1 = min(r0, r), max(r1, r + 1), min(c0, c), max(c1, c + 1)
    if r1 == 0:
        return 0, 0, 0, 0
    return max(r0 - 1, 0), min(r1 + 1, h), max(c0 - 1, 0), min(c1 + 1, w)


@njit(cache=True)
def _sorted_neighbours(depth, mask, r, c, buf):
    """Depths of the masked pixels of the 3x3 block around (r, c) into ``buf``, ascending
    (insertion sort); returns how many there are."""
    h, w = depth.shape
    m = 0
    for i in range(max(r - 1, 0), min(r + 2, h)):
        for j in range(max(c - 1, 0), min(c + 2, w)):
            if mask[i, j]:
                m = _insert_sorted(buf, m, np.int32(depth[i, j]))
    return m


@njit(cache=True)
def _fill_dropouts(depth, foreground, min_neighbours, box):
    """Fill pixels without a reading that foreground surrounds (in place, one pass), within
    ``box`` (of :func:`_foreground`)."""
    r0, r1, c0, c1 = box
    size = (r1 - r0) * (c1 - c0)
    buf = np.empty(9, dtype=np.int32)
    fill_r = np.empty(size, dtype=np.int64)
    fill_c = np.empty(size, dtype=np.int64)
    fill_d = np.empty(size, dtype=np.int32)
    n = 0
    for r in range(r0, r1):
        for c in range(c0, c1):
            if depth[r, c] != 0:
                continue
            m = _sorted_neighbours(depth, foreground, r, c, buf)
            if m >= min_neighbours:
                fill_r[n], fill_c[n], fill_d[n] = r, c, buf[(m - 1) // 2]
                n += 1
    for k in range(n):
        depth[fill_r[k], fill_c[k]] = fill_d[k]
        foreground[fill_r[k], fill_c[k]] = True


@njit(cache=True)
def _remove_contour(depth, foreground, jump_mm, box, out):
    """The foreground less its outer ring and the far side of depth jumps into ``out``
    (zeros outside ``box``, of :func:`_foreground`)."""
    h, w = depth.shape
    r0, r1, c0, c1 = box
    for r in range(r0, r1):
        for c in range(c0, c1):
            keep = foreground[r, c]
            if keep:
                d = np.int32(depth[r, c])
                for i in range(r - 1, r + 2):
                    for j in range(c - 1, c + 2):
                        if (
                            i < 0
                            or i >= h
                            or j < 0
                            or j >= w
                            or not foreground[i, j]
                            or np.int32(depth[i, j]) < d - jump_mm
                        ):
                            keep = False
            out[r, c] = keep


@njit(cache=True)
def _median_backproject(depth, mask, box, fx, fy, cx, cy, depth_m, points, cloud, pixels, total):
    """The 3x3 median filter of the masked depths and their points (within ``box``, of
    :func:`_foreground`), in row-major order."""
    r0, r1, c0, c1 = box
    buf = np.empty(9, dtype=np.int32)
    n = 0
    for r in range(r0, r1):
        for c in range(c0, c1):
            if not mask[r, c]:
                continue
            m = _sorted_neighbours(depth, mask, r, c, buf)
            z = 0.0005 * (buf[(m - 1) // 2] + buf[m // 2])  # median in metres
            x = (cx - c) / fx * z
            y = (cy - r) / fy * z
            depth_m[r, c] = z
            points[r, c, 0] = x
            points[r, c, 1] = y
            points[r, c, 2] = z
            cloud[n, 0] = x
            cloud[n, 1] = y
            cloud[n, 2] = z
            pixels[n, 0] = r
            pixels[n, 1] = c
            total[0] += x
            total[1] += y
            total[2] += z
            n += 1
