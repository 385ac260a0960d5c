"""The hybrid tracker: one depth frame in, one pose out (paper Sect. 3, Fig. 1).

Per frame: preparation (point cloud, background subtraction, contour removal, median
filter) and the viewing direction (Sect. 2); geodesic extrema (Sect. 3.2); the local
optimisation of the previous pose (Sect. 3.1); the database lookup from the first five
extrema, refined by local optimisation (Sect. 3.3); and the vote between the two
hypotheses by the sparse Hausdorff distances (Sect. 3.4).  One addition to the paper: while
tracking, the lookup normalises its query by the previous pose's facing rather than the
frame's plane fit (``TrackerParams.previous_facing_gap_deg``).

Modes (for the paper's ablation, Fig. 5): ``hybrid`` does all of the above, ``local``
only the local optimisation (initialised from the database on the first frame and after a
loss), ``db`` only the database lookup (the pose of the database, unrefined).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from depthpose.body import BodyModel
from depthpose.body.kinect import kinect_joints
from depthpose.body.model import scaled_joints
from depthpose.camera import Intrinsics
from depthpose.orientations import Orientations
from depthpose.skeleton import END_EFFECTOR_INDEX, JOINT_INDEX, N_JOINTS, PARENTS, TRACKING_STATES
from depthpose.tracker.database import PoseDatabase
from depthpose.tracker.extrema import geodesic_extrema
from depthpose.tracker.floor import LevelView, estimate_floor
from depthpose.tracker.graph import GraphParams, build_body_graph
from depthpose.tracker.limbs import ARM_CLASH_WEIGHT, ARM_TORSO_WEIGHT, REACH_CANDIDATES, ArmChooser
from depthpose.tracker.localopt import CloudIndex, LocalOptimiser, LocalOptParams, Pose
from depthpose.tracker.lookup import LookupParams, lookup
from depthpose.tracker.normalise import facing_direction, normalise_pose
from depthpose.tracker.personalise import N_GROUPS, ShapeEstimator, ShapeParams, joint_scales, personal_body
from depthpose.tracker.preprocess import PrepParams, prepare_frame, working_background
from depthpose.tracker.silhouette import Silhouette
from depthpose.tracker.viewdir import (
    NormalisingTransform,
    ViewDirectionSmoother,
    direction_angle,
    fit_view_direction,
    wrap_angle,
)
from depthpose.tracker.voting import TRUNCATE_M, cloud_to_mesh_distance, mesh_to_cloud_distance, vote

MODES: tuple[str, ...] = ("hybrid", "local", "db")
#: The stages of the paper's Table 1, in its order.
STAGES: tuple[str, ...] = ("prep", "local_opt", "extrema", "lookup", "voting")

N_LOOKUP_EXTREMA = 5
N_VOTING_EXTREMA = 20
#: Body pixels this close to the image border are where a body cut off by the frame (legs out
#: of view, a close upper body) leaves it: sources of the geodesic extrema from the start, so
#: that no extremum lies at or beside the cut (``geodesic_extrema(cut=)``).
BORDER_MARGIN_PX = 3


@dataclass(frozen=True, slots=True)
class TrackerParams:
    """Parameters of the tracker, with the stages' own parameter sets."""

    prep: PrepParams = PrepParams()
    local: LocalOptParams = LocalOptParams()
    lookup: LookupParams = LookupParams()
    #: The root (HipCenter) lies behind the cloud's centroid, which sits on the visible front
    #: surface: this offset (normalised frame, metres; +Z is away from the camera) maps the
    #: centroid to the root estimate used as the origin of the lookup's features.
    #: Measured: (-0.008, -0.089, 0.090) +- 1 cm on simulated sr4000 frames of male1591 at 2.6 m.
    root_offset_m: tuple[float, float, float] = (0.0, -0.09, 0.09)
    #: A winning hypothesis whose mean C-to-cloud distance exceeds this has lost the body:
    #: the next frame starts from the database alone (metres).
    lost_distance_m: float = 0.08
    #: A joint is "tracked" when some of its C vertices face the camera within this of the
    #: cloud, "inferred" otherwise (metres).
    tracked_distance_m: float = 0.05
    #: Gauss-Newton iterations for the database pose, which starts farther from the cloud than
    #: the previous pose does (``local.iterations``).  Measured on the six held-out clips:
    #: with damping 0.03, 4 -> 52.5 mm, 8 -> 48.6 mm, 12 -> 46.0 mm (each 4 more cost ~1.3 ms).
    database_iterations: int = 12
    #: The lookup normalises its query by the previous pose's facing (its torso joints, as
    #: the database is normalised) instead of the frame's plane fit when the two differ by at
    #: most this (degrees; 0: always the plane fit, the paper's).  The plane fit through the
    #: visible front of a turned torso leans towards the camera (held-out punches turned by
    #: 45 degrees: 20 degrees mean error, the tracked pose's facing 10).  The gap guards
    #: against a pose turned front to back.  Full accuracy suite, hybrid mean joint error:
    #: 0 -> 86.9 mm, 60 -> 81.8, 90 -> 80.4, 120 -> 78.8, 150 -> 78.3, 180 -> 78.3.
    previous_facing_gap_deg: float = 120.0
    #: The top of the head lies this far above the Head joint (the head's centre; metres):
    #: where a body cut off at the bottom of the image is placed from its highest extremum.
    head_top_m: float = 0.10
    #: Personalise the body model: estimate the person's bone lengths while tracking
    #: (:mod:`depthpose.tracker.personalise`); False keeps the model's own shape.
    personalise: bool = True
    #: After the vote, choose each arm again among the winner's, the other hypothesis' and a
    #: hanging arm (:mod:`depthpose.tracker.limbs`).
    arm_alternatives: bool = True
    #: The weight of the arm choice's volume term: a forearm inside the chest counts against
    #: an arm (:mod:`depthpose.tracker.limbs`, where the measurements are; 0: off).
    arm_torso_weight: float = ARM_TORSO_WEIGHT
    #: The weight of the arm choice's clash term: a forearm inside the other arm's counts
    #: against an arm (:mod:`depthpose.tracker.limbs`, where the measurements are; 0: off).
    arm_clash_weight: float = ARM_CLASH_WEIGHT
    #: At most this many arms reaching for geodesic extrema join each arm's choice (0: none).
    arm_reach_candidates: int = REACH_CANDIDATES
    #: A frame without a previous pose (the first, or after a loss) is fused this many times,
    #: each pass taking the one before's result as its previous pose: the database pose alone
    #: gets one fit from far away, the later passes the local fit and the vote (1: the paper's).
    initial_passes: int = 2
    shape: ShapeParams = ShapeParams()
    #: A new shape estimate is applied to the model at most every this many frames (the
    #: pose fits settle to it in between), and only when a group changed by more than
    #: ``shape_change`` (relative).
    shape_every: int = 4
    shape_change: float = 0.01
    #: Frames without a person after which the shape is forgotten (2 s at 30 fps).
    shape_forget_frames: int = 60

    def __post_init__(self) -> None:
        if isinstance(self.initial_passes, bool) or not isinstance(self.initial_passes, int) or self.initial_passes < 1:
            raise ValueError(f"`initial_passes` must be an integer >= 1, got {self.initial_passes!r}")


@dataclass(frozen=True, eq=False)
class FrameFeatures:
    """The features stage's output for one frame (paper Sect. 2 and 3.2): what the lookup
    and the fusion stages need, in the camera frame, or for a tilted camera in the frame of a
    level camera at its place (``to_camera``; :class:`depthpose.tracker.floor.LevelView`)."""

    has_person: bool
    cloud: np.ndarray  # (n, 3) float32, the prepared body points
    depth_m: np.ndarray  # (H, W) float32, prepared depth (0 off the body), for occlusion
    intrinsics: Intrinsics  # of the working resolution
    centroid: np.ndarray  # (3,) float64, the pivot of the normalisation
    view_angle: float  # smoothed viewing direction phi, radians (see viewdir)
    extrema: np.ndarray  # (<=20, 3) float64 geodesic extrema in the order found
    timings_ms: dict[str, float]  # "prep" and "extrema"
    #: (3, 3) rotation of these features' frame into the camera's; None: they are the camera's.
    to_camera: np.ndarray | None = None

    @property
    def normalising_transform(self) -> NormalisingTransform:
        return NormalisingTransform(self.centroid, self.view_angle)

    @functools.cached_property
    def silhouette(self) -> Silhouette:
        """The body's silhouette in ``depth_m`` (made once, on first use)."""
        return Silhouette.of(self.depth_m, self.intrinsics)


#: The base optimisers of a body, made once per body and parameters: a LocalOptimiser does not
#: change once made (``reshaped`` makes another), so every person's :class:`Fusion` shares them,
#: and a person newly tracked costs no set-up (20-80 ms a Fusion before).  The optimisers hold
#: their body, so the cache keeps the bodies it serves: the newest :data:`BASE_OPTIMISER_BODIES`.
_BASE_OPTIMISERS: dict[tuple[int, LocalOptParams, int], tuple[BodyModel, tuple[LocalOptimiser, ...]]] = {}
BASE_OPTIMISER_BODIES = 8


def _base_optimisers(body: BodyModel, params: TrackerParams) -> tuple[LocalOptimiser, ...]:
    """The local fit's, the database fit's and the vote's optimisers of ``body`` (shared)."""
    key = (id(body), params.local, params.database_iterations)
    found = _BASE_OPTIMISERS.get(key)
    if found is not None and found[0] is body:
        return found[1]
    made = (
        LocalOptimiser(body, params.local),
        LocalOptimiser(body, replace(params.local, iterations=params.database_iterations)),
        # The same numba skinning over every vertex: the posed mesh of the vote.
        LocalOptimiser(replace(body, correspondence_vertices=np.arange(body.n_vertices))),
    )
    _BASE_OPTIMISERS[key] = (body, made)
    while len(_BASE_OPTIMISERS) > BASE_OPTIMISER_BODIES:
        del _BASE_OPTIMISERS[next(iter(_BASE_OPTIMISERS))]
    return made


@dataclass(frozen=True, eq=False)
class LocalFit:
    """The "local" hypothesis fitted ahead of the vote (:meth:`Fusion.fit_local`)."""

    features: FrameFeatures
    previous: Pose
    index: CloudIndex  # the frame's cloud index, shared with the database fit and the vote
    pose: Pose
    ms: float  # the fit's time


@dataclass(frozen=True, slots=True)
class PoseEstimate:
    """The tracker's answer for one frame (camera frame, metres).

    ``joints`` is NaN and ``winner`` is ``"none"`` when no person is in view.
    """

    joints: np.ndarray  # (20, 3) float64
    states: tuple[str, ...]  # per joint: "tracked", "inferred" or "not_tracked"
    winner: str  # "local", "database" or "none"
    has_person: bool
    timings_ms: dict[str, float]  # per stage of STAGES, plus "total"
    extrema5: np.ndarray  # (<=5, 3) the lookup's extrema, camera frame
    extrema20: np.ndarray  # (<=20, 3) the voting's extrema, camera frame
    scores: dict[str, tuple[float, float]] = field(default_factory=dict)  # hypothesis -> (d_mesh_cloud, d_cloud_mesh)
    view_angle: float = math.nan  # smoothed viewing direction phi, radians
    pose: Pose | None = None  # the full pose (root position and rotations)
    note: str = ""  # why the tracker did what it did (lost, no database, ...)
    bone_scales: np.ndarray | None = None  # (20,) the person's bones against the model's (personalised)
    #: The joints' orientations, bone lengths and joint offsets of ``pose`` on the body it was fitted
    #: with: their forward kinematics gives ``joints`` (depthpose.orientations); None without a person.
    orientations: Orientations | None = None

    def turned(self, rotation: np.ndarray) -> PoseEstimate:
        """The estimate turned by ``rotation`` (3, 3) about the camera: from a level camera's
        frame into the camera's (:attr:`FrameFeatures.to_camera`)."""
        r = np.asarray(rotation, dtype=np.float64)
        return replace(
            self,
            joints=self.joints @ r.T,
            extrema5=self.extrema5 @ r.T,
            extrema20=self.extrema20 @ r.T,
            pose=None if self.pose is None else self.pose.turned(r),
            orientations=None if self.orientations is None else self.orientations.turned(r),
        )


class FeatureExtractor:
    """Preparation, viewing direction and geodesic extrema (paper Sect. 2, 3.2), per camera.

    Stateful through the viewing-direction smoother and the block size of the downsampling:
    with ``params.max_points`` the block grows beyond ``params.downsample`` while the body
    would have more points than that (a person close to the sensor), so that the cost per
    frame stays bounded at any distance; it shrinks again with a margin
    (:data:`BLOCK_HYSTERESIS`), so a body at the bound does not switch every frame.  The
    background is downsampled once per block size, not with every frame.
    """

    def __init__(self, params: PrepParams = PrepParams()) -> None:
        self.params = params
        self._smoother = ViewDirectionSmoother()
        self._graph_params: dict[tuple[float, float, float], GraphParams] = {}
        self.block = int(params.downsample)
        self._background: tuple[np.ndarray, int, np.ndarray] | None = None  # (given, block, working)
        # (given background, camera, its level view or None, the background as the view sees it)
        self._level: tuple[np.ndarray, Intrinsics, LevelView | None, np.ndarray] | None = None
        self._cut_band: tuple[tuple, np.ndarray] | None = None  # ((shape, block, view), band)

    @property
    def level_view(self) -> LevelView | None:
        """The level view of the last frame's camera (None: taken as level, or no background)."""
        return None if self._level is None else self._level[2]

    def reset(self) -> None:
        """A new sequence, or nobody in view: the smoother forgets, the block size starts over."""
        self._smoother.reset()
        self.block = int(self.params.downsample)

    def extract(
        self, depth_mm: np.ndarray, intrinsics: Intrinsics, background_mm: np.ndarray | None = None
    ) -> FrameFeatures:
        """Features of one depth frame (uint16 mm, 0 = no reading); no person -> ``has_person`` False.

        A camera whose background frame shows it tilted (``params.level_min_tilt_deg``) is
        levelled: the frame and the background are seen through its :class:`LevelView` and the
        features are in the level frame (``to_camera``)."""
        t0 = time.perf_counter()
        view = self._level_view(background_mm, intrinsics)
        if view is not None:
            assert self._level is not None
            depth_mm, background_mm, intrinsics = view.warp(depth_mm), self._level[3], view.intrinsics
        to_camera = None if view is None else view.to_camera
        block = self.block
        frame = prepare_frame(
            depth_mm,
            intrinsics,
            self._working_background(background_mm, np.shape(depth_mm), block),
            params=self.params,
            block=block,
        )
        self._next_block(frame.n_points * block * block, np.shape(depth_mm))
        if not frame.has_person:
            self.reset()
            return FrameFeatures(
                False,
                frame.cloud,
                frame.depth_m,
                frame.intrinsics,
                np.full(3, np.nan),
                math.nan,
                np.zeros((0, 3)),
                {"prep": (time.perf_counter() - t0) * 1e3, "extrema": 0.0},
                to_camera,
            )
        t1 = time.perf_counter()
        # The edge threshold by the pixel footprint where the body is, up to 3 m: a close body
        # seen through large blocks must not join an arm to the torso 10 cm behind it.
        distance = min(GRAPH_DISTANCE_STEP_M * math.ceil(frame.centroid[2] / GRAPH_DISTANCE_STEP_M), 3.0)
        key = (frame.intrinsics.fx, frame.intrinsics.fy, distance)
        if key not in self._graph_params:
            self._graph_params[key] = GraphParams.for_camera(frame.intrinsics, distance_m=distance)
        body_graph = build_body_graph(frame.points, frame.mask, params=self._graph_params[key])
        if body_graph.elsewhere.any():  # the person alone: the fit, the vote and the root ignore the others
            frame = frame.restricted_to(frame.mask & ~body_graph.elsewhere)
        t2 = time.perf_counter()
        phi = self._smoother.update(fit_view_direction(frame.cloud, frame.centroid))
        t3 = time.perf_counter()
        rows, cols = body_graph.graph.node_pixel[:, 0], body_graph.graph.node_pixel[:, 1]
        cut = self._cut_pixels(frame.mask.shape, block, view)[rows, cols]
        extrema = geodesic_extrema(body_graph.graph, n=N_VOTING_EXTREMA, cut=cut).points.astype(np.float64)
        t4 = time.perf_counter()
        return FrameFeatures(
            True,
            frame.cloud,
            frame.depth_m,
            frame.intrinsics,
            frame.centroid,
            phi,
            extrema,
            {"prep": (t1 - t0 + t3 - t2) * 1e3, "extrema": (t2 - t1 + t4 - t3) * 1e3},
            to_camera,
        )

    def _level_view(self, background_mm: np.ndarray | None, intrinsics: Intrinsics) -> LevelView | None:
        """The level view of a camera tilted by ``params.level_min_tilt_deg`` or more, from the
        floor of its background frame (once per background); None for a level camera, without
        a background, or when the background shows no floor."""
        if background_mm is None or not math.isfinite(self.params.level_min_tilt_deg):
            return None
        kept = self._level
        if kept is not None and kept[0] is background_mm and kept[1] == intrinsics:
            return kept[2]
        view = None
        try:
            floor = estimate_floor(background_mm, intrinsics)
            view = LevelView.of(floor, intrinsics)
        except ValueError:
            pass  # no floor in view (or tilted past what a level camera can show): taken as level
        if view is not None and view.tilt_deg < self.params.level_min_tilt_deg:
            view = None
        self._level = (background_mm, intrinsics, view, background_mm if view is None else view.warp(background_mm))
        return view

    def _cut_pixels(self, shape: tuple[int, ...], block: int, view: LevelView | None) -> np.ndarray:
        """(H, W) bool at the working resolution: the pixels within :data:`BORDER_MARGIN_PX` of
        where the camera's view ends (the image border; for a level view, its footprint's)."""
        key = (tuple(shape), block, view)
        if self._cut_band is not None and self._cut_band[0] == key:
            return self._cut_band[1]
        seen = np.ones(shape, dtype=np.uint8) if view is None else view.footprint(block)[: shape[0], : shape[1]]
        size = 2 * BORDER_MARGIN_PX + 1
        inner = cv2.erode(
            seen.astype(np.uint8), np.ones((size, size), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0
        )
        band = seen.astype(bool) & ~np.asarray(inner, dtype=bool)
        self._cut_band = (key, band)
        return band

    def _working_background(
        self, background_mm: np.ndarray | None, shape: tuple[int, ...], block: int
    ) -> np.ndarray | None:
        if background_mm is None or block == 1 or len(shape) != 2:
            return background_mm
        kept = self._background
        if kept is not None and kept[0] is background_mm and kept[1] == block:
            return kept[2]
        working = working_background(background_mm, (shape[0], shape[1]), block)
        self._background = (background_mm, block, working)
        return working

    def _next_block(self, camera_points: int, shape: tuple[int, ...]) -> None:
        """The block size for the next frame from this one's body points at the camera's
        resolution (``camera_points``): the least multiple of ``params.downsample`` that
        brings them within ``params.max_points``; a smaller one than now only when the
        points stay within the bound by :data:`BLOCK_HYSTERESIS`."""
        limit = self.params.max_points
        if not limit or camera_points == 0 or len(shape) != 2:
            return
        need = self._least_block(camera_points, limit, min(shape))
        relaxed = self._least_block(camera_points * BLOCK_HYSTERESIS, limit, min(shape))
        if need > self.block:
            self.block = need
        elif relaxed < self.block:
            self.block = relaxed

    def _least_block(self, camera_points: float, limit: int, side: int) -> int:
        base = int(self.params.downsample)
        block = base
        while camera_points / (block * block) > limit and side // (block + base) >= MIN_WORKING_SIDE_PX:
            block += base
        return block


#: The body's distance is rounded up to this for the pixel graph's edge threshold.
GRAPH_DISTANCE_STEP_M = 0.25
#: A block size shrinks only when the body's points at the smaller size stay this far within
#: ``PrepParams.max_points``: a body at the bound keeps its block size.
BLOCK_HYSTERESIS = 1.3
#: The block never grows so large that the image's shorter side has fewer pixels than this.
MIN_WORKING_SIDE_PX = 48


class DatabaseLookup:
    """The database hypothesis from the first five extrema (paper Sect. 3.3), unrefined.

    Parameters
    ----------
    body : BodyModel
        The tracking model (for the previous pose's joints).
    database : PoseDatabase or None
        Without one the hypothesis is the rest pose facing the actor's viewing direction.
    """

    def __init__(self, body: BodyModel, database: PoseDatabase | None, params: TrackerParams = TrackerParams()) -> None:
        if database is not None:
            database.check_body_model(body.rest_joints, strict=False)
        self.body = body
        self.database = database
        self.params = params
        self._kinematics = LocalOptimiser(body, params.local)  # numba forward kinematics

    def hypothesis(self, features: FrameFeatures, previous: Pose | None, bone_scales: np.ndarray | None = None) -> Pose:
        """The chosen database pose placed in the camera frame at the root estimate.

        ``bone_scales`` (20,) are the person's bones against the model's
        (:mod:`depthpose.tracker.personalise`; None: the model's own): the query is scaled to
        the database's body per end effector, by the ratio of the chains root -> end
        effector (the paper normalises for body size).  The previous pose's joints are those
        of the database's body.
        """
        joints = None if previous is None else self._kinematics.joint_positions(previous)
        normalise = self._normalisation(features, joints)
        root_normalised = normalise.pivot + np.asarray(self.params.root_offset_m)
        hidden = out_of_view(features.silhouette.cut)
        if hidden[_FEET].any() and len(features.extrema) and self.database is not None:
            # Legs out of view: the cloud's centroid is the chest's, not the pelvis's.  The
            # highest extremum is the top of the head; the root lies the database's mean head
            # height and the head's half height below it.
            top = normalise.apply(features.extrema)
            root_normalised = root_normalised.copy()
            root_normalised[1] = (
                top[:, 1].max() - self.params.head_top_m - self.database.mean_end_effectors[_HEAD][0, 1]
            )
        if self.database is None or len(features.extrema) < N_LOOKUP_EXTREMA:
            # No database, or too few extrema to label (a tiny or shredded body): the rest
            # pose facing the actor's viewing direction, for the local optimisation to fit.
            rotations = np.tile(np.eye(3), (N_JOINTS, 1, 1))
            rotations[0] = normalise.rotation.T @ np.diag([-1.0, 1.0, -1.0])  # model +Z -> facing
            return Pose(normalise.invert(root_normalised), rotations)
        to_database = self._to_database(bone_scales)
        query = (normalise.apply(features.extrema[:N_LOOKUP_EXTREMA]) - root_normalised) * to_database[:, None]
        prev_ee = prev_joints = None
        if joints is not None and previous is not None:
            prev_ee = normalise.apply(joints[END_EFFECTOR_INDEX]) - root_normalised
            prev_joints, _ = normalise_pose(previous.root_position, previous.rotations, joints)
        all_extrema = (normalise.apply(features.extrema) - root_normalised) * float(np.mean(to_database))
        result = lookup(
            self.database,
            query,
            prev_ee,
            prev_joints,
            params=self.params.lookup,
            all_extrema=all_extrema,
            out_of_view=hidden,
        )
        rotations = result.rotations.astype(np.float64).copy()
        rotations[0] = normalise.rotation.T @ rotations[0]
        return Pose(normalise.invert(root_normalised), rotations)

    def _to_database(self, bone_scales: np.ndarray | None) -> np.ndarray:
        """(5,) per end effector, the database body's chain root -> end effector over the person's."""
        if bone_scales is None:
            return np.ones(N_LOOKUP_EXTREMA)
        person = scaled_joints(self.body.rest_joints, np.asarray(bone_scales, dtype=np.float64))
        return _chain_lengths(self._database_joints) / _chain_lengths(person)

    @functools.cached_property
    def _database_joints(self) -> np.ndarray:
        return self.body.rest_joints if self.database is None else self.database.rest_joints

    def _normalisation(self, features: FrameFeatures, previous_joints: np.ndarray | None) -> NormalisingTransform:
        """The lookup's normalisation (paper Sect. 2): the frame's plane fit, or the previous
        pose's facing where it is within ``previous_facing_gap_deg`` of that fit."""
        plane = features.normalising_transform
        if previous_joints is None or self.params.previous_facing_gap_deg <= 0:
            return plane
        phi = direction_angle(facing_direction(previous_joints))
        if abs(wrap_angle(phi - plane.phi)) > math.radians(self.params.previous_facing_gap_deg):
            return plane
        return NormalisingTransform(plane.pivot, phi)


_FEET = np.isin(END_EFFECTOR_INDEX, [JOINT_INDEX["FootLeft"], JOINT_INDEX["FootRight"]])
_HEAD = END_EFFECTOR_INDEX == JOINT_INDEX["Head"]


def out_of_view(cut: np.ndarray) -> np.ndarray:
    """(5,) the end effectors an image that cuts the body cannot show: the feet when the
    bottom edge cuts it (a close upper body, legs out of view), the head when the top does."""
    return (_FEET & bool(cut[1])) | (_HEAD & bool(cut[0]))


def _chain_lengths(rest_joints: np.ndarray) -> np.ndarray:
    """(5,) rest length of the bone chain from the root to each end effector."""
    bones = np.linalg.norm(rest_joints - rest_joints[np.maximum(PARENTS, 0)], axis=1)
    out = np.zeros(len(END_EFFECTOR_INDEX))
    for k, j in enumerate(END_EFFECTOR_INDEX):
        while j > 0:
            out[k] += bones[j]
            j = PARENTS[j]
    return out


class Fusion:
    """Local optimisation of the hypotheses and the vote (paper Sect. 3.1, 3.4), and the
    person's body shape (:mod:`depthpose.tracker.personalise`) when ``params.personalise``."""

    def __init__(self, body: BodyModel, params: TrackerParams = TrackerParams()) -> None:
        self.body = body
        self.params = params
        self._base = _base_optimisers(body, params)
        self.optimiser, self.database_optimiser, self._mesh = self._base
        self._segment_of_c = body.segment[self.optimiser.subset]
        self._arms = ArmChooser(
            self.optimiser, params.arm_torso_weight, params.arm_reach_candidates, params.arm_clash_weight
        )
        self.shape = ShapeEstimator(body, params.shape) if params.personalise else None
        self.group_scales = np.ones(N_GROUPS)
        self._since_shape = 0
        self._absent = 0

    @property
    def bone_scales(self) -> np.ndarray | None:
        """(20,) the person's bones against the model's; None without personalisation."""
        return None if self.shape is None else joint_scales(self.group_scales)

    def no_person(self) -> None:
        """A frame without a person: after ``shape_forget_frames`` of them the shape is
        forgotten (the next person may be another)."""
        self._absent += 1
        if self._absent == self.params.shape_forget_frames:
            self.reset()

    def reset(self) -> None:
        """Back to the model's own shape (a new person)."""
        if self.shape is not None:
            self.shape.reset()
            self._set_shape(np.ones(N_GROUPS))

    def _set_shape(self, group_scales: np.ndarray) -> None:
        self.group_scales = np.asarray(group_scales, dtype=np.float64).copy()
        joints, vertices = personal_body(self.body, self.group_scales)
        self.optimiser, self.database_optimiser, self._mesh = (o.reshaped(joints, vertices) for o in self._base)
        self._arms = self._arms.reshaped(self.optimiser)
        self._since_shape = 0

    def _learn_shape(self, pose: Pose, index: CloudIndex, features: FrameFeatures, silhouette: Silhouette) -> None:
        """One frame for the shape estimate; a new shape applied when due and changed."""
        assert self.shape is not None, "called with personalisation only"
        self.shape.observe(
            self.optimiser, self.group_scales, pose, index, depth_m=features.depth_m, silhouette=silhouette
        )
        self._since_shape += 1
        if self._since_shape < self.params.shape_every:
            return
        estimate = self.shape.group_scales
        if np.max(np.abs(estimate / self.group_scales - 1.0)) > self.params.shape_change:
            self._set_shape(estimate)

    def fit_local(self, features: FrameFeatures, previous: Pose) -> LocalFit:
        """The "local" hypothesis of a frame alone (Sect. 3.1): ``previous`` locally optimised,
        for :meth:`fuse` (``local=``) to vote on once the database pose is there; the fit needs
        no database pose, so a pipeline runs it while the lookup works."""
        t = time.perf_counter()
        index = CloudIndex(features.cloud, features.intrinsics)
        pose = self._fit(self.optimiser, previous, index, features)
        return LocalFit(features, previous, index, pose, (time.perf_counter() - t) * 1e3)

    def fuse(
        self,
        features: FrameFeatures,
        previous: Pose | None,
        database_pose: Pose | None,
        *,
        refine_database: bool = True,
        note: str = "",
        local: LocalFit | None = None,
    ) -> tuple[PoseEstimate, Pose | None]:
        """The final pose of a frame (camera frame) and the pose to carry to the next (the
        features' frame; None: lost).

        ``previous`` is locally optimised into the "local" hypothesis (or was, by
        :meth:`fit_local`: ``local``); ``database_pose`` is refined (unless ``refine_database``
        is False, the ``db`` ablation) into the "database" hypothesis; the vote picks one.  At
        least one must be given.  Without a previous pose the frame is fused
        ``initial_passes`` times, each pass's result the next one's previous pose (the database
        pose is refined once).
        """
        if previous is None and database_pose is None:
            raise ValueError("fuse needs the previous pose, a database pose, or both")
        if local is not None and (local.features is not features or local.previous is not previous):
            raise ValueError("`local` is the fit of other features or another previous pose")
        self._absent = 0
        timings = dict.fromkeys(STAGES, 0.0)
        timings.update(features.timings_ms)
        # Shared by both fits and the vote.
        index = CloudIndex(features.cloud, features.intrinsics) if local is None else local.index
        silhouette = features.silhouette
        refined: Pose | None = None  # the database pose refined: the same in every pass
        passes = self.params.initial_passes if previous is None and refine_database else 1
        for _ in range(passes):
            t = time.perf_counter()
            hypotheses: dict[str, Pose] = {}
            if local is not None:
                hypotheses["local"] = local.pose
                timings["local_opt"] += local.ms
            elif previous is not None:
                hypotheses["local"] = self._fit(self.optimiser, previous, index, features)
            if database_pose is not None:
                if refined is None:
                    refined = (
                        self._fit(self.database_optimiser, database_pose, index, features)
                        if refine_database
                        else database_pose
                    )
                hypotheses["database"] = refined
            timings["local_opt"] += (time.perf_counter() - t) * 1e3
            t = time.perf_counter()
            scored = {name: self._score(pose, index, features, silhouette) for name, pose in hypotheses.items()}
            scores = {name: s[0] for name, s in scored.items()}
            winner = vote(scores) if len(scores) > 1 else next(iter(scores))
            final = hypotheses[winner]
            if self.params.arm_alternatives and scores[winner][0] <= self.params.lost_distance_m:
                others = [pose for name, pose in hypotheses.items() if name != winner]
                chosen = self._arms.choose(final, others, index, features.depth_m, silhouette, features.extrema)
                if chosen is not final:
                    final = chosen
                    scored[winner] = self._score(final, index, features, silhouette)
                    scores[winner] = scored[winner][0]
            timings["voting"] += (time.perf_counter() - t) * 1e3
            previous = final  # an initialisation's next pass: the first result as the previous pose
        _, facing, distances, joints, glob = scored[winner]
        # On the body the joints were computed with (the shape may change below).
        orientations = self._mesh.body.orientations(final.root_position, final.rotations, global_rotations=glob)
        states = self._joint_states(facing, distances)
        carry: Pose | None = final
        if scores[winner][0] > self.params.lost_distance_m:
            carry = None  # lost: the next frame starts from the database
            note = (note + "; " if note else "") + "lost: the model no longer fits the cloud"
        elif self.shape is not None and scores[winner][0] <= self.params.shape.max_fit_distance_m:
            self._learn_shape(final, index, features, silhouette)
        estimate = PoseEstimate(
            joints=joints,
            states=states,
            winner=winner,
            has_person=True,
            timings_ms=timings,
            extrema5=features.extrema[:N_LOOKUP_EXTREMA],
            extrema20=features.extrema,
            scores=scores,
            view_angle=features.view_angle,
            pose=final,
            note=note,
            bone_scales=None if self.shape is None else joint_scales(self.group_scales),
            orientations=orientations,
        )
        if features.to_camera is not None:  # a levelled camera: the answer in the camera's frame
            estimate = estimate.turned(features.to_camera)
        return estimate, carry

    @staticmethod
    def _fit(optimiser: LocalOptimiser, pose: Pose, index: CloudIndex, features: FrameFeatures) -> Pose:
        """``pose`` refined against the frame's cloud by ``optimiser`` (Sect. 3.1)."""
        return optimiser.fit(
            pose,
            index.cloud,
            index,
            depth_m=features.depth_m,
            intrinsics=features.intrinsics,
            silhouette=features.silhouette,
        )[0]

    def _score(
        self, pose: Pose, index: CloudIndex, features: FrameFeatures, silhouette: Silhouette
    ) -> tuple[tuple[float, float], np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The vote's two distances, the facing C vertices in view (rows of C) with their
        cloud distances, the joint positions (20, 3) and the global rotations (20, 3, 3)."""
        facing, distances = self.optimiser.facing_distances(
            pose, index, distance_upper_bound=TRUNCATE_M, depth_m=features.depth_m, silhouette=silhouette
        )
        mesh, _, positions, glob = self._mesh.subset_vertices(pose)
        joints = kinect_joints(positions, glob, stature_m=self._mesh.body.stature)
        return (
            (mesh_to_cloud_distance(distances), cloud_to_mesh_distance(features.extrema, mesh)),
            facing,
            distances,
            joints,
            glob,
        )

    def _joint_states(self, facing: np.ndarray, distances: np.ndarray) -> tuple[str, ...]:
        """ "tracked" for the joints with a facing C vertex near the cloud, else "inferred"."""
        tracked = np.zeros(N_JOINTS, dtype=bool)
        tracked[self._segment_of_c[facing[distances < self.params.tracked_distance_m]]] = True
        return tuple(TRACKING_STATES[2] if t else TRACKING_STATES[1] for t in tracked)


def no_person_estimate(features: FrameFeatures | None, note: str = "no person in view") -> PoseEstimate:
    """The explicit "no person" answer for a frame (None: no one's features were made)."""
    timings = dict.fromkeys(STAGES, 0.0)
    timings.update({} if features is None else features.timings_ms)
    timings["total"] = sum(timings.values())
    return PoseEstimate(
        joints=np.full((N_JOINTS, 3), np.nan),
        states=(TRACKING_STATES[0],) * N_JOINTS,
        winner="none",
        has_person=False,
        timings_ms=timings,
        extrema5=np.zeros((0, 3)),
        extrema20=np.zeros((0, 3)),
        note=note,
    )


class Tracker:
    """The hybrid pose tracker of Baak et al. (2011), one instance per camera, in process.

    The three stages (:class:`FeatureExtractor`, :class:`DatabaseLookup`, :class:`Fusion`)
    are the same objects the services run in separate processes.

    Parameters
    ----------
    body : BodyModel
        The tracking model (its proportions should match the database's).
    database : PoseDatabase or None
        Needed by modes ``hybrid`` and ``db``; ``local`` initialises from it (or from the
        rest pose without one).
    mode : {"hybrid", "local", "db"}
    params : TrackerParams
    """

    def __init__(
        self,
        body: BodyModel,
        database: PoseDatabase | None,
        *,
        mode: str = "hybrid",
        params: TrackerParams = TrackerParams(),
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"`mode` must be one of {', '.join(MODES)}, got {mode!r}")
        if database is None and mode in ("hybrid", "db"):
            raise ValueError(f"mode {mode!r} needs a pose database")
        self.body = body
        self.mode = mode
        self.params = params
        self.features = FeatureExtractor(params.prep)
        self.lookup = DatabaseLookup(body, database, params)
        self.fusion = Fusion(body, params)
        self._previous: Pose | None = None

    def reset(self) -> None:
        """Forget the previous pose and viewing direction (a new sequence)."""
        self._previous = None
        self.features.reset()
        self.fusion.reset()

    @property
    def previous_pose(self) -> Pose | None:
        return self._previous

    def track(
        self, depth_mm: np.ndarray, intrinsics: Intrinsics, background_mm: np.ndarray | None = None
    ) -> PoseEstimate:
        """Estimate the pose in one depth frame (uint16 mm, 0 = no reading)."""
        t0 = time.perf_counter()
        features = self.features.extract(depth_mm, intrinsics, background_mm)
        if not features.has_person:
            self._previous = None
            self.fusion.no_person()
            return no_person_estimate(features)
        previous = self._previous if self.mode in ("hybrid", "local") else None
        database_pose = None
        note = ""
        t = time.perf_counter()
        if self.mode in ("hybrid", "db") or previous is None:
            database_pose = self.lookup.hypothesis(features, self._previous, self.fusion.bone_scales)
            if self.mode == "local":
                note = (
                    "initialised from the database"
                    if self.lookup.database is not None
                    else "initialised from the rest pose (no database)"
                )
        lookup_ms = (time.perf_counter() - t) * 1e3
        estimate, self._previous = self.fusion.fuse(
            features, previous, database_pose, refine_database=self.mode != "db", note=note
        )
        estimate.timings_ms["lookup"] = lookup_ms
        estimate.timings_ms["total"] = (time.perf_counter() - t0) * 1e3
        return estimate
