"""Depth-sensor models: turn a rendered depth image into what a real camera would report.

The paper's input is the raw, noisy depth of a time-of-flight camera (Baak et al. 2011,
Sect. 2: SwissRanger SR4000, also Kinect), whose artefacts its preprocessing has to
survive: "flying" (mixed) pixels at depth edges, which is why contour pixels are
deleted, and noise, which is why a 3x3 median filter is applied.  A
:class:`SensorModel` reproduces these effects on a noiseless depth image in metres
(from :mod:`depthpose.sim.render` and :mod:`depthpose.sim.scene`) and quantises the
result to the uint16 millimetres of a recording (0 = no reading).

The steps of :meth:`SensorModel.apply`, in order:

1. depth edges: a pixel is on an edge when one of its 4 neighbours differs by more than
   ``max(edge_jump_m, edge_jump_rel * nearer depth)`` (a relative part, so that a floor
   seen at a grazing angle is not an edge);
2. flying pixels: an edge pixel takes, with probability ``flying_prob``, a depth drawn
   uniformly between its own and that of its neighbour across the edge;
3. systematic bias ``z * (1 + bias_scale) + bias_m``;
4. Gaussian noise with ``sigma(z) = sigma_a_m + sigma_b_per_m * z**2``;
5. disparity quantisation (structured light): ``1/z`` is rounded to a multiple of
   ``disparity_step_per_m``, so the depth step is about ``disparity_step_per_m * z**2``;
6. missing pixels: random dropout, extra dropout at edges, dropout at grazing incidence
   (angle between the surface normal and the ray, estimated from the depth image), and
   the shadow of a structured-light projector at ``shadow_baseline_m`` to the camera's
   left (+X);
7. readings outside ``[min_range_m, max_range_m]`` become 0; rounding to millimetres
   (a reading above 65535 mm, which uint16 cannot hold, becomes 0 as well).

``noise_scale`` multiplies the random parts (sigma and the flying and dropout
probabilities, which are clipped to 1) but neither the bias nor the quantisation;
:meth:`SensorModel.heavy` gives a heavy-noise variant.  :meth:`SensorModel.off` only
rounds to millimetres.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from depthpose._jit import njit
from depthpose.camera import KINECT, KINECT_HALF, SR4000, Intrinsics


@dataclass(frozen=True, slots=True)
class SensorModel:
    """Noise, artefacts and quantisation of a depth camera (see the module docstring).

    All lengths are metres, probabilities are per pixel and frame.  The presets
    (:func:`sensor_preset`) document where their values come from.
    """

    name: str = "custom"
    #: The camera whose images this model is applied to; needed for the grazing-angle
    #: estimate and the projector shadow (pixels per metre), None if neither is used.
    camera: Intrinsics | None = None
    sigma_a_m: float = 0.0  # constant part of the noise sigma, metres
    sigma_b_per_m: float = 0.0  # quadratic part: sigma = a + b * z**2, 1/metre
    bias_m: float = 0.0  # systematic offset added to every reading, metres
    bias_scale: float = 0.0  # systematic relative scale error (0.003 = +0.3 %)
    disparity_step_per_m: float = 0.0  # step of 1/z between disparity levels, 1/metre; 0 = off
    flying_prob: float = 0.0  # chance that an edge pixel takes a mixed depth
    edge_jump_m: float = 0.05  # a neighbour at least this much farther ...
    edge_jump_rel: float = 0.03  # ... and this fraction of the nearer depth makes an edge
    edge_dropout_prob: float = 0.0  # extra chance of no reading on an edge pixel
    dropout_prob: float = 0.0  # chance of no reading anywhere
    grazing_start_deg: float = 75.0  # incidence angle where grazing dropout starts ...
    grazing_dropout_prob: float = 0.0  # ... rising linearly to this chance at 90 degrees
    shadow_baseline_m: float = 0.0  # projector offset along +X (camera's left); 0 = no shadow
    min_range_m: float = 0.0  # readings nearer than this are reported as 0
    max_range_m: float = math.inf  # readings farther than this are reported as 0
    noise_scale: float = 1.0  # multiplies sigma and the flying/dropout chances

    def __post_init__(self) -> None:
        for name in (
            "sigma_a_m",
            "sigma_b_per_m",
            "disparity_step_per_m",
            "edge_jump_m",
            "edge_jump_rel",
            "shadow_baseline_m",
            "min_range_m",
            "noise_scale",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"`{name}` must be finite and >= 0, got {value!r}")
        for name in ("flying_prob", "edge_dropout_prob", "dropout_prob", "grazing_dropout_prob"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"`{name}` must be a probability in [0, 1], got {value!r}")
        if not (math.isfinite(self.bias_m) and math.isfinite(self.bias_scale) and self.bias_scale > -1):
            raise ValueError(f"bias must be finite with `bias_scale` > -1, got {self.bias_m!r}, {self.bias_scale!r}")
        if not 0.0 <= self.grazing_start_deg < 90.0:
            raise ValueError(f"`grazing_start_deg` must be in [0, 90), got {self.grazing_start_deg!r}")
        if not self.min_range_m < self.max_range_m:
            raise ValueError(f"need `min_range_m` < `max_range_m`, got {self.min_range_m!r}, {self.max_range_m!r}")
        if self.camera is None and (self.shadow_baseline_m > 0 or self.grazing_dropout_prob > 0):
            raise ValueError(f"sensor {self.name!r}: projector shadow and grazing dropout need `camera`")

    @classmethod
    def off(cls) -> SensorModel:
        """The noiseless sensor: exact rounding to millimetres, nothing else."""
        return cls(name="off")

    def heavy(self, factor: float = 3.0) -> SensorModel:
        """The same sensor with ``factor`` times the noise and the flying/dropout chances."""
        if not (math.isfinite(factor) and factor >= 0):
            raise ValueError(f"`factor` must be finite and >= 0, got {factor!r}")
        return replace(self, noise_scale=self.noise_scale * factor)

    def to_dict(self) -> dict:
        """The parameters as standard-JSON values (for recording metadata); no limit is None."""
        return {
            key: (None if isinstance(value, float) and math.isinf(value) else value)
            for key, value in asdict(self).items()
        }

    def sigma(self, depth_m) -> np.ndarray:
        """Standard deviation of the Gaussian noise at depth ``depth_m``, metres."""
        z = np.asarray(depth_m, dtype=np.float64)
        return self.noise_scale * (self.sigma_a_m + self.sigma_b_per_m * z * z)

    def _chance(self, probability: float) -> float:
        return min(1.0, probability * self.noise_scale)

    def _checked(self, depth_m: np.ndarray) -> np.ndarray:
        depth_m = np.asarray(depth_m)
        if depth_m.ndim != 2 or not np.issubdtype(depth_m.dtype, np.floating):
            raise ValueError(f"`depth_m` must be (H, W) float metres, got {depth_m.shape} {depth_m.dtype}")
        if self.camera is not None and depth_m.shape != self.camera.shape:
            raise ValueError(f"`depth_m` must be {self.camera.shape} for sensor {self.name!r}, got {depth_m.shape}")
        return depth_m

    def apply(self, depth_m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """What the sensor reports for a scene of true depth ``depth_m``.

        Parameters
        ----------
        depth_m : (H, W) float
            Noiseless depth in metres; ``inf``, NaN or <= 0 where nothing is hit.  Must
            be ``camera.shape`` when the model has a camera.
        rng : numpy.random.Generator
            Source of all randomness (same seed, same output).

        Returns
        -------
        (H, W) uint16
            Millimetres, 0 = no reading.
        """
        shape = self._checked(depth_m).shape
        noisy = self.sigma_a_m > 0 or self.sigma_b_per_m > 0
        normal = (
            rng.standard_normal(shape, dtype=np.float32)
            if noisy and self.noise_scale > 0
            else np.empty((0, 0), dtype=np.float32)
        )
        random = (
            self.flying_prob > 0 or self.dropout_prob > 0 or self.edge_dropout_prob > 0 or self.grazing_dropout_prob > 0
        )
        uniform = (
            rng.random((2,) + shape, dtype=np.float32)
            if random and self.noise_scale > 0
            else np.empty((0, 0, 0), dtype=np.float32)
        )
        return self.apply_drawn(depth_m, normal, uniform)

    def apply_drawn(self, depth_m: np.ndarray, normal: np.ndarray, uniform: np.ndarray) -> np.ndarray:
        """:meth:`apply` with the random numbers given (for tests and replays).

        Parameters
        ----------
        depth_m : (H, W) float
            As for :meth:`apply`.
        normal : (H, W) float32 or (0, 0)
            Standard normal deviate per pixel; empty for no noise.
        uniform : (2, H, W) float32 or (0, 0, 0)
            Uniform [0, 1) numbers per pixel: ``[0]`` decides a flying pixel (and, divided
            by the chance, where between the two depths it lands), ``[1]`` a dropout;
            empty for neither.
        """
        depth = np.ascontiguousarray(self._checked(depth_m), dtype=np.float32)
        shape = depth.shape
        if normal.size and normal.shape != shape:
            raise ValueError(f"`normal` must be {shape} or empty, got {normal.shape}")
        if uniform.size and uniform.shape != (2,) + shape:
            raise ValueError(f"`uniform` must be {(2,) + shape} or empty, got {uniform.shape}")
        # Without a camera neither the shadow nor the grazing estimate is used (__post_init__).
        camera = self.camera or Intrinsics(1.0, 1.0, 0.0, 0.0, shape[1], shape[0])
        out = np.empty(shape, dtype=np.uint16)
        _sense(
            depth,
            np.ascontiguousarray(normal, dtype=np.float32),
            np.ascontiguousarray(uniform, dtype=np.float32),
            (camera.cx - np.arange(shape[1])) / camera.fx,
            (camera.cy - np.arange(shape[0])) / camera.fy,
            self.noise_scale * self.sigma_a_m,
            self.noise_scale * self.sigma_b_per_m,
            self.bias_m,
            self.bias_scale,
            self.disparity_step_per_m,
            self._chance(self.flying_prob),
            self.edge_jump_m,
            self.edge_jump_rel,
            self._chance(self.edge_dropout_prob),
            self._chance(self.dropout_prob),
            math.radians(self.grazing_start_deg),
            self._chance(self.grazing_dropout_prob),
            camera.fx * self.shadow_baseline_m,
            self.min_range_m,
            self.max_range_m,
            out,
        )
        return out


@njit(cache=True)
def _surface(z):
    """A depth value as a float64 surface distance: ``inf`` for no surface (inf, NaN, <= 0)."""
    z = float(z)  # float32 input: compute in float64 (also without the JIT, under NEP 50)
    if np.isfinite(z) and z > 0.0:
        return z
    return np.inf


@njit(cache=True)
def _tangent(depth, v, u, dv, du, z0, ray_x, ray_y):
    """Surface tangent at pixel (v, u) along the image direction (dv, du).

    The vector to the 3D point of the neighbour on that axis (either side) whose depth
    is nearer to ``z0``, so that at a depth edge the pixel's own surface is used; for a
    plane it lies exactly in the plane.  With no neighbour on a surface, the tangent of
    a fronto-parallel surface.  ``ray_x[u], ray_y[v]`` are ``(cx - u) / fx, (cy - v) / fy``.
    """
    height, width = depth.shape
    best = np.inf
    zb = 0.0
    vb, ub = v, u
    for side in (1, -1):  # on a tie the backward neighbour wins
        vv, uu = v + side * dv, u + side * du
        if vv < 0 or vv >= height or uu < 0 or uu >= width:
            continue
        zn = _surface(depth[vv, uu])
        if np.isfinite(zn) and (abs(zn - z0) < best or (side == -1 and abs(zn - z0) == best)):
            best, zb, vb, ub = abs(zn - z0), zn, vv, uu
    if not np.isfinite(best):  # fronto-parallel: x falls with u, y with v (only the direction matters)
        return -1.0 * du, -1.0 * dv, 0.0
    return zb * ray_x[ub] - z0 * ray_x[u], zb * ray_y[vb] - z0 * ray_y[v], zb - z0


@njit(cache=True)
def _edge_partner(depth, v, u, z0, jump_m, jump_rel):
    """Whether pixel (v, u) at depth z0 is on a depth edge, and the depth across it.

    The 4-neighbour with the largest jump above ``max(jump_m, jump_rel * nearer)``
    wins; ``inf`` (no surface) next to a surface counts as an edge.
    """
    height, width = depth.shape
    best = 0.0
    partner = z0
    for dv, du in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        vv, uu = v + dv, u + du
        if vv < 0 or vv >= height or uu < 0 or uu >= width:
            continue
        zn = _surface(depth[vv, uu])
        jump = abs(zn - z0)
        if jump > jump_m and jump > best and jump > jump_rel * min(z0, zn):
            best = jump
            partner = zn
    return best > 0.0, partner


@njit(cache=True)
def _sense(
    depth,
    normal,
    uniform,
    ray_x,
    ray_y,
    sigma_a,
    sigma_b,
    bias_m,
    bias_scale,
    disparity_step,
    p_flying,
    jump_m,
    jump_rel,
    p_edge_drop,
    p_drop,
    graze_start,
    p_graze,
    shadow_k,
    min_range,
    max_range,
    out,
):
    height, width = depth.shape
    noisy = normal.shape[0] > 0
    random = uniform.shape[0] > 0
    cos2_graze_start = np.cos(graze_start) ** 2
    find_edges = random and (p_flying > 0.0 or p_edge_drop > 0.0)
    for v in range(height):
        reach = -np.inf  # largest projector column w seen so far in this row
        for u in range(width):
            out[v, u] = 0
            z0 = _surface(depth[v, u])
            finite = np.isfinite(z0)
            # Projector shadow: a pixel to the left with a larger w hides this one.
            if shadow_k > 0.0:
                w = u + (shadow_k / z0 if finite else 0.0)
                shadowed = u > 0 and w < reach
                reach = max(reach, w)
                if shadowed:
                    continue
            if not finite:
                continue
            edge = False
            partner = z0
            if find_edges:
                edge, partner = _edge_partner(depth, v, u, z0, jump_m, jump_rel)
            z = z0
            if edge and p_flying > 0.0 and random and np.isfinite(partner):
                r = uniform[0, v, u]
                if r < p_flying:
                    z += (r / p_flying) * (partner - z)
            z = z * (1.0 + bias_scale) + bias_m
            if noisy:
                z += (sigma_a + sigma_b * z * z) * normal[v, u]
            if disparity_step > 0.0 and z > 0.0:
                level = np.rint(1.0 / (z * disparity_step))
                z = 1.0 / (disparity_step * level) if level > 0.0 else np.inf
            if random:
                keep = 1.0 - p_drop
                if edge:
                    keep *= 1.0 - p_edge_drop
                if p_graze > 0.0:
                    # Incidence angle: between the ray and the normal from the two tangents.
                    ax, ay, az = _tangent(depth, v, u, 0, 1, z0, ray_x, ray_y)
                    bx, by, bz = _tangent(depth, v, u, 1, 0, z0, ray_x, ray_y)
                    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
                    px, py, pz = z0 * ray_x[u], z0 * ray_y[v], z0
                    dot = nx * px + ny * py + nz * pz
                    norm2 = (nx * nx + ny * ny + nz * nz) * (px * px + py * py + pz * pz)
                    cos2 = dot * dot / norm2 if norm2 > 0.0 else 1.0  # parallel tangents: no estimate
                    if cos2 < cos2_graze_start:  # acos only for the few grazing pixels
                        angle = np.arccos(np.sqrt(cos2))
                        keep *= 1.0 - p_graze * (angle - graze_start) / (0.5 * np.pi - graze_start)
                if uniform[1, v, u] >= keep:
                    continue
            if not (min_range <= z <= max_range):
                continue
            mm = np.rint(z * 1000.0)
            if mm <= 65535.0:
                out[v, u] = np.uint16(mm)


#: SwissRanger SR4000 (the paper's camera), from the MESA Imaging datasheet where
#: it gives a figure: repeatability (1 sigma) about 4 mm at 2 m, absolute accuracy
#: +-10 mm, 5 m non-ambiguity range at 30 MHz modulation.
_SR4000 = SensorModel(
    name="sr4000",
    camera=SR4000,
    sigma_a_m=0.002,
    sigma_b_per_m=0.0005,  # 4 mm at 2 m (datasheet), 12 mm at 4.5 m
    bias_m=0.005,  # inside the +-10 mm absolute accuracy
    flying_prob=0.5,  # time-of-flight pixels straddling an edge mix both returns (why the paper deletes contours)
    edge_dropout_prob=0.1,  # low-amplitude edge pixels rejected by the confidence filter
    dropout_prob=0.002,  # isolated low-confidence pixels
    grazing_start_deg=75.0,
    grazing_dropout_prob=0.5,  # little light returns at grazing incidence
    min_range_m=0.1,
    max_range_m=5.0,  # beyond 5 m the phase wraps: treated as no reading
)

#: Microsoft Kinect v1 (structured light).  Disparity is measured in 1/8 pixel
#: steps, which makes 1/z a multiple of about 2.85e-3 / m (Khoshelham & Elberink,
#: Sensors 2012; OpenKinect's fit gives 3.07e-3): a 2.6 cm step at 3 m.  Their random
#: error, about 4 cm at 5 m, is half a disparity step of noise plus the quantisation.
_KINECT = SensorModel(
    name="kinect",
    camera=KINECT,
    sigma_a_m=0.0015,
    sigma_b_per_m=0.001425,  # half a disparity step: 14 mm at 3 m, 37 mm at 5 m
    bias_scale=0.003,  # illustrative residual scale error: 7.5 mm at 2.5 m
    disparity_step_per_m=0.00285,
    flying_prob=0.1,  # structured light mostly loses edge pixels rather than mixing them
    edge_dropout_prob=0.4,  # the speckle pattern is broken at depth edges
    dropout_prob=0.005,
    grazing_start_deg=70.0,
    grazing_dropout_prob=0.8,  # speckles smear at grazing incidence
    shadow_baseline_m=0.075,  # IR projector to IR camera, about 7.5 cm
    min_range_m=0.5,
    max_range_m=8.0,  # raw (OpenNI / libfreenect) range; the SDK clamps to 0.8-4 m
)

SENSOR_PRESETS: dict[str, SensorModel] = {
    "sr4000": _SR4000,
    "kinect": _KINECT,
    "kinect-half": replace(_KINECT, name="kinect-half", camera=KINECT_HALF),  # same sensor, 320x240
}


def sensor_preset(name: str) -> SensorModel:
    """The sensor model of a camera preset (``sr4000``, ``kinect``, ``kinect-half``)."""
    try:
        return SENSOR_PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown sensor {name!r}; choose one of {', '.join(SENSOR_PRESETS)}") from None
