"""Local optimisation of the skinned body model against the point cloud (paper Sect. 3.1).

Articulated ICP: the predicted positions of the vertex subset C find their closest
points in the cloud; a damped Gauss-Newton (Levenberg-Marquardt) step over the pose
parameters (root translation, root orientation, 19 bone rotations) pulls them there;
joint limits are enforced after every step; correspondences are found anew each
iteration.

Strategy: rotations are updated by small world-frame rotation vectors ``w_k`` turning
the subtree of joint ``k`` about its pivot ``q_k`` (the parent joint; the root turns
about itself).  For a skinned vertex ``x`` the derivative is
``dx/dw_k = s_k(x) [e_a x (x - q_k)]`` where ``s_k(x)`` is the vertex's total skinning
weight on joints in the subtree of ``k``; ``dx/dt = I`` for the root translation.

A fit is one numba kernel (see :mod:`depthpose.tracker._localopt_kernels`); per
iteration: the posed subset C, its facing vertices less those hidden behind nearer
readings, their nearest cloud points, the correspondences, the normal equations (summed
per vertex, over its ancestors' joints only), the solve, the update and the joint limits.
The nearest cloud points come from a :class:`CloudIndex`: the cloud filed by the pixel each
point projects to, searched exactly in the few pixels about a vertex's own (a kd-tree
query of the ~220 facing vertices took 55 % of a fit; the index, warm-started from the
previous iteration's answers, about a third of that).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, replace

import numpy as np

from depthpose.body import BodyModel
from depthpose.body.model import joint_frames
from depthpose.camera import Intrinsics
from depthpose.skeleton import JOINT_INDEX, N_JOINTS, PARENTS, descendants_mask
from depthpose.tracker._localopt_kernels import (
    _MIN_DEPTH,
    _bucket_cloud,
    _clamp_to_limits,
    _fit,
    _forward_kinematics,
    _nearest_points,
    _pairs,
    _penetration_depth,
    _posed_subset,
    _shape_information,
    _unoccluded,
)
from depthpose.tracker.silhouette import Silhouette, cut_edges

N_PARAMS = 3 + 3 * N_JOINTS
_FOREARM_JOINTS = [JOINT_INDEX[n] for n in ("WristLeft", "HandLeft", "WristRight", "HandRight")]


@dataclass(frozen=True, slots=True)
class LocalOptParams:
    """Parameters of the local optimisation (paper Sect. 3.1)."""

    iterations: int = 4  # "a few" Gauss-Newton iterations per frame
    max_correspondence_m: float = 0.30  # farther pairs are outliers (another limb, background)
    robust_scale_m: float = 0.05  # Cauchy weight 1 / (1 + (d / scale)^2) per pair
    #: Levenberg-Marquardt damping, relative to mean(diag JtJ).  Six held-out sr4000 clips,
    #: hybrid mean joint error: 0.002 -> 62.1 mm, 0.01 -> 50.6, 0.02 -> 49.2, 0.03 -> 48.6,
    #: 0.05 -> 49.6 (lighter damping lets joints with few correspondences swing wildly).
    damping: float = 0.03
    stiffness: float = 0.0  # pull of every rotation towards the start pose per step
    cloud_samples: int = 400  # cloud points pulling their nearest C vertex (0: off)
    cloud_weight: float = 1.0  # weight of the cloud -> model term
    #: A cloud sample no model vertex covers in the image (none projects within
    #: ``cover_spacing_m`` of it, about the spacing of C) pulls the vertex projecting nearest
    #: with this weight and Cauchy scale: the body the camera sees must be explained (the
    #: silhouette term the other way round, Wei et al. 2012); 0 keeps the 3-D pair.
    uncovered_weight: float = 1.0
    uncovered_scale_m: float = 0.15
    cover_spacing_m: float = 0.05
    #: With the depth image given, a C vertex facing the camera is still hidden when the
    #: image holds a reading nearer than the vertex by this much (an arm in front of the
    #: chest): it is left out instead of being pulled onto the occluder (metres).
    occlusion_margin_m: float = 0.06
    #: Stop early when an iteration improved the mean correspondence distance by less than
    #: this (metres); 0 runs every iteration.
    #: Six held-out clips: 0 -> 46.2 mm, 2e-4 -> 46.5 mm, 5e-4 -> 47.6 mm (~1.5 ms faster).
    tolerance_m: float = 2e-4
    #: With the frame's silhouette given, each C vertex that projects off it is pulled towards
    #: the ray through its nearest silhouette pixel with this weight (relative to one
    #: model -> cloud pair) and a Cauchy scale of ``silhouette_scale_m`` (Wei et al. 2012).
    #: The fit once also pushed each C vertex more than 3 cm in front of the measured surface
    #: back to it (Ganapathi et al. 2012's free-space constraint): an arm held in front of
    #: the chest a few centimetres off the real one was pressed into the chest and kept there.
    #: Without that push (the arm choice still scores it, ``limbs.ArmChooser.scores``), UTD-MHAD
    #: trial 1, hybrid, raw / hands and wrists (mm): 76.0 / 133.4 -> 75.5 / 132.5; quick
    #: simulated suite 60.8 -> 60.2 mm.
    silhouette_weight: float = 1.0
    silhouette_scale_m: float = 0.10
    #: The forearms and hands stay out of the torso, a capsule of this radius about the spine
    #: (HipCenter - Spine - ShoulderCenter): each C vertex of theirs inside is pushed out with
    #: ``penetration_weight``.  A local fit otherwise folds an arm that hangs against the side
    #: into the chest, where the depth explains it as well (real Kinect frames: forearm or
    #: hand within 12 cm of the spine axis in 49 % of such frames, 1 % for the Kinect SDK).
    torso_radius_m: float = 0.10
    penetration_weight: float = 1.0


#: The paper's local optimisation: no silhouette, torso or uncovered-body terms.
PAPER_LOCAL = LocalOptParams(silhouette_weight=0.0, penetration_weight=0.0, uncovered_weight=0.0)


@dataclass(frozen=True, slots=True)
class Pose:
    """A pose of the 20-joint chain in the camera frame (see depthpose.kinematics)."""

    root_position: np.ndarray  # (3,) float64 metres
    rotations: np.ndarray  # (20, 3, 3) float64

    def turned(self, rotation: np.ndarray) -> Pose:
        """The pose turned by ``rotation`` (3, 3) about the camera (the root and its
        orientation; the joints' local rotations stay)."""
        r = np.asarray(rotation, dtype=np.float64)
        rotations = np.array(self.rotations, dtype=np.float64)
        rotations[0] = r @ rotations[0]
        return Pose(r @ np.asarray(self.root_position, dtype=np.float64), rotations)


def clamp_to_limits(body: BodyModel, rotations: np.ndarray) -> np.ndarray:
    """Rotations with every joint's rotation vector (in its frame) clipped to the limits.

    Parameters
    ----------
    body : BodyModel
        Its ``frames`` and ``limits`` define the boxes.
    rotations : (20, 3, 3) float
        Root orientation and local bone rotations; the root is left alone.

    Returns
    -------
    (20, 3, 3) float64
        A new array; joints within their limits are unchanged.
    """
    out = _rotations_array(rotations, "rotations")
    _clamp_to_limits(
        np.ascontiguousarray(body.frames, dtype=np.float64), np.ascontiguousarray(body.limits, dtype=np.float64), out
    )
    return out


class CloudIndex:
    """Exact nearest-neighbour search in a point cloud through the image it projects to.

    The correspondence search of the local optimisation (paper Sect. 3.1) and of the vote
    (Sect. 3.4).  Each point is filed under the pixel ``intrinsics`` projects it to; a
    query scans the pixels about its own projection, then the pixel box that every point
    nearer than the best found must project into, so the answer is the exact nearest point
    (cKDTree's, up to ties), for any cloud and camera: points off the image or behind the
    camera are scanned for every query.  Fast when the cloud is the camera's own (one point
    per pixel) and the queries lie near its surface.

    Parameters
    ----------
    cloud : (n, 3) float
        Camera-frame points in metres, finite.
    intrinsics : Intrinsics or None
        The camera the cloud was seen by; None frames the cloud in a virtual camera at the
        origin looking along +Z (about one point per pixel).

    Attributes
    ----------
    cloud : (n, 3) float64
    intrinsics : Intrinsics
    """

    def __init__(self, cloud: np.ndarray, intrinsics: Intrinsics | None = None) -> None:
        cloud = np.ascontiguousarray(cloud, dtype=np.float64)
        if cloud.ndim != 2 or cloud.shape[1] != 3:
            raise ValueError(f"`cloud` must be (n, 3), got {cloud.shape}")
        if not np.isfinite(cloud).all():
            raise ValueError("`cloud` must be finite")
        self.cloud = cloud
        self.intrinsics = _framing_camera(cloud) if intrinsics is None else intrinsics
        c = self.intrinsics
        start, filed, order, spill = _bucket_cloud(cloud, c.fx, c.fy, c.cx, c.cy, c.width, c.height)
        # The `index` tuple of the kernels.
        self._index = (
            cloud,
            start,
            filed,
            order,
            spill,
            float(c.fx),
            float(c.fy),
            float(c.cx),
            float(c.cy),
            int(c.width),
            int(c.height),
        )

    def __len__(self) -> int:
        return len(self.cloud)

    @property
    def arrays(self) -> tuple:
        """The index as the kernels take it (``_nearest_points``' ``index`` tuple)."""
        return self._index

    def query(self, points: np.ndarray, *, distance_upper_bound: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """The nearest cloud point of each point, as ``cKDTree.query`` answers it.

        Parameters
        ----------
        points : (m, 3) float
        distance_upper_bound : float
            Only points nearer than this count (metres).

        Returns
        -------
        distances : (m,) float64
            inf where no cloud point is within the bound.
        indices : (m,) int64
            Rows of ``cloud``; ``len(cloud)`` where none is within the bound.
        """
        points = np.ascontiguousarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"`points` must be (m, 3), got {points.shape}")
        if not distance_upper_bound > 0:
            raise ValueError(f"`distance_upper_bound` must be > 0 metres, got {distance_upper_bound!r}")
        dist = np.empty(len(points))
        idx = np.empty(len(points), dtype=np.int64)
        _nearest_points(
            points,
            np.arange(len(points)),
            self._index,
            float(distance_upper_bound),
            dist,
            idx,
            np.full(len(points), -1, dtype=np.int64),
        )
        return dist, idx


def _framing_camera(cloud: np.ndarray) -> Intrinsics:
    """A camera at the origin looking along +Z whose image frames the cloud's points in front
    of it at about one point per pixel (at most 1024 pixels a side)."""
    front = cloud[cloud[:, 2] > _MIN_DEPTH]
    if len(front) == 0:
        return Intrinsics(1.0, 1.0, 0.0, 0.0, 1, 1)  # everything spills
    a, b = front[:, 0] / front[:, 2], front[:, 1] / front[:, 2]
    span_a, span_b = max(float(np.ptp(a)), 1e-9), max(float(np.ptp(b)), 1e-9)
    f = math.sqrt(len(front) / (span_a * span_b))
    f = min(f, 1023.0 / span_a, 1023.0 / span_b)
    return Intrinsics(
        f, f, f * float(a.max()), f * float(b.max()), int(math.ceil(f * span_a)) + 1, int(math.ceil(f * span_b)) + 1
    )


def capsule_penetration(x: np.ndarray, axis: np.ndarray, rows: np.ndarray, radius_m: float) -> float:
    """Mean over ``rows`` of the points ``x`` of how deep each lies inside the capsule of
    ``radius_m`` about the polyline ``axis`` ((m, 3) joint positions; metres, 0 outside)."""
    return float(
        _penetration_depth(
            np.ascontiguousarray(x, dtype=np.float64),
            np.ascontiguousarray(axis, dtype=np.float64),
            np.asarray(rows, dtype=np.int64),
            radius_m,
        )
    )


def torso_penetration(x: np.ndarray, positions: np.ndarray, rows: np.ndarray, radius_m: float) -> float:
    """Mean over ``rows`` of the posed C vertices ``x`` of how deep each lies inside the torso,
    a capsule of ``radius_m`` about the axis HipCenter - Spine - ShoulderCenter of the joint
    ``positions`` (metres; 0 for a vertex outside)."""
    return capsule_penetration(x, positions[:3], rows, radius_m)


class LocalOptimiser:
    """Articulated ICP of one body model's vertex subset C against point clouds.

    Parameters
    ----------
    body : BodyModel
        The tracking model; its ``correspondence_vertices`` are the subset C.
    params : LocalOptParams
    """

    def __init__(self, body: BodyModel, params: LocalOptParams = LocalOptParams()) -> None:
        self.body = body
        self.params = params
        self.subset = body.correspondence_vertices
        w = body.weights[self.subset].astype(np.float64)  # (k, 20)
        subtree_weight = np.ascontiguousarray(w @ descendants_mask().T.astype(np.float64))
        rest_joints = np.asarray(body.rest_joints, dtype=np.float64)
        pivot_joint = np.where(PARENTS < 0, 0, PARENTS)
        active, n_active = _padded_nonzero(subtree_weight)
        weight_joint, n_weights = _padded_nonzero(w)
        weight_value = np.take_along_axis(w, weight_joint, axis=1)
        normals = _vertex_normals(body.rest_vertices, body.triangles)[self.subset]
        # Inputs of _posed_subset after the pose.
        self._skinning = (
            PARENTS,
            rest_joints - rest_joints[np.maximum(PARENTS, 0)],
            pivot_joint,
            np.ascontiguousarray(rest_joints[pivot_joint]),
            weight_joint,
            np.ascontiguousarray(weight_value),
            n_weights,
            np.ascontiguousarray(body.rest_vertices[self.subset], dtype=np.float64),
            np.ascontiguousarray(normals, dtype=np.float64),
        )
        # The C vertices of the forearms and hands, kept out of the torso.
        segment = body.segment[self.subset]
        self._limb_rows = np.flatnonzero(np.isin(segment, _FOREARM_JOINTS)).astype(np.int64)
        # The `model` tuple of _gauss_newton_step.
        self._model = (
            PARENTS,
            pivot_joint,
            active,
            n_active,
            subtree_weight,
            *_elimination_order(subtree_weight),
            np.ascontiguousarray(body.frames, dtype=np.float64),
            np.ascontiguousarray(body.limits, dtype=np.float64),
        )

    def reshaped(self, rest_joints: np.ndarray, rest_vertices: np.ndarray) -> LocalOptimiser:
        """This optimiser for the same mesh in another shape (a personalised body, see
        :mod:`depthpose.tracker.personalise`): new rest joints (20, 3) and rest vertices
        (n, 3) of the whole mesh.  Cheap: the skinning weights, the subset C, the parameter
        order and the vertex normals (nearly unchanged by a bone's scale) are kept."""
        rest_joints = np.ascontiguousarray(rest_joints, dtype=np.float64)
        rest_vertices = np.ascontiguousarray(rest_vertices, dtype=np.float64)
        if rest_joints.shape != (N_JOINTS, 3) or rest_vertices.shape != self.body.rest_vertices.shape:
            raise ValueError(
                f"`rest_joints` must be ({N_JOINTS}, 3) and `rest_vertices` "
                f"{self.body.rest_vertices.shape}, got {rest_joints.shape}, {rest_vertices.shape}"
            )
        out = copy.copy(self)
        frames = joint_frames(rest_joints)
        out.body = replace(self.body, rest_joints=rest_joints, rest_vertices=rest_vertices, frames=frames)
        pivot_joint = self._skinning[2]
        out._skinning = (
            self._skinning[0],
            rest_joints - rest_joints[np.maximum(PARENTS, 0)],
            pivot_joint,
            np.ascontiguousarray(rest_joints[pivot_joint]),
            *self._skinning[4:7],
            np.ascontiguousarray(rest_vertices[self.subset]),
            self._skinning[8],
        )
        out._model = (*self._model[:7], frames, self._model[8])
        return out

    def pairs(
        self, pose: Pose, index: CloudIndex, *, depth_m: np.ndarray | None = None, silhouette: Silhouette | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The correspondence pairs of the fit at ``pose``, summed per C vertex (what a next
        Gauss-Newton step would use; the body-shape estimate of
        :mod:`depthpose.tracker.personalise` uses them).

        Returns
        -------
        vertices : (k, 3) float64
            The posed C vertices.
        weight : (k,) float64
            ``W_v``, the summed weight of each vertex's pairs (0: none).
        residual : (k, 3) float64
            ``R_v``, the weighted sum of its residuals (vertex - target).
        """
        root, rotations = _pose_arrays(pose)
        depth, camera = (
            (_NO_DEPTH, (1.0, 1.0, 0.0, 0.0)) if depth_m is None else _depth_image(depth_m, index.intrinsics)
        )
        _, _, x, weight, residual, _, _ = _pairs(
            root,
            rotations,
            self._skinning,
            index._index,
            self._samples(index.cloud),
            *self._evidence(depth, camera, silhouette),
            self._options,
            np.full(len(self.subset), -1, dtype=np.int64),
        )
        return x, weight, residual

    def shape_information(
        self,
        pose: Pose,
        index: CloudIndex,
        group_of_joint: np.ndarray,
        *,
        depth_m: np.ndarray | None = None,
        silhouette: Silhouette | None = None,
        vertices: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """How the fit's pairs at ``pose`` inform the body's shape, the pose eliminated
        (:mod:`depthpose.tracker.personalise`).

        Parameters
        ----------
        group_of_joint : (20, G) float
            Which shape parameter (a log scale) scales each joint's bone.
        vertices : (k,) bool, optional
            The C vertices whose pairs count (default all).

        Returns
        -------
        information : (G, G) float64
            The Gauss-Newton matrix of the shape parameters with the pose's own step solved
            for (the Schur complement of the damped pose block).
        gradient : (G,) float64
            The gradient of the pairs' cost in the shape parameters, likewise; a joint step
            of pose and shape would change the shape by ``-information^-1 gradient``.
        """
        root, rotations = _pose_arrays(pose)
        depth, camera = (
            (_NO_DEPTH, (1.0, 1.0, 0.0, 0.0)) if depth_m is None else _depth_image(depth_m, index.intrinsics)
        )
        return _shape_information(
            root,
            rotations,
            self._skinning,
            self._model,
            index._index,
            self._samples(index.cloud),
            *self._evidence(depth, camera, silhouette),
            self._options,
            np.ascontiguousarray(group_of_joint, dtype=np.float64),
            np.ones(len(self.subset), dtype=np.bool_)
            if vertices is None
            else np.ascontiguousarray(vertices, dtype=np.bool_),
        )

    @property
    def skinning(self) -> tuple:
        """The subset C's skinning as the kernels take it (``_posed_subset``'s arguments
        before the pose)."""
        return self._skinning

    def subset_vertices(self, pose: Pose) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The posed subset C (paper Sect. 3.1) by forward kinematics and blend skinning.

        Returns
        -------
        vertices : (k, 3) float64
        normals : (k, 3) float64
            Blended rest normals (not renormalised).
        positions : (20, 3) float64
            Joint positions.
        global_rotations : (20, 3, 3) float64
        """
        root, rotations = _pose_arrays(pose)
        positions, glob, x, normals, _ = _posed_subset(*self._skinning, root, rotations)
        return x, normals, positions, glob

    def facing_distances(
        self,
        pose: Pose,
        index: CloudIndex,
        *,
        distance_upper_bound: float,
        depth_m: np.ndarray | None = None,
        silhouette: Silhouette | None = None,
        rows: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The posed C vertices facing the camera and their nearest cloud points' distances
        (the vote's mesh -> cloud term, paper Sect. 3.4).

        With ``depth_m`` (the prepared depth image in ``index.intrinsics``), vertices beyond
        an image edge that cuts the body are left out: they cannot be seen (:func:`cut_edges`;
        pass the frame's ``silhouette`` to reuse its edges).  ``rows`` (of C) restricts the
        answer to those vertices.

        Returns
        -------
        facing : (f,) int64
            Rows of C whose blended normal points to the camera at the origin.
        distances : (f,) float64
            To the nearest point of ``index``; inf beyond ``distance_upper_bound``.
        """
        root, rotations = _pose_arrays(pose)
        _, _, x, _, facing = _posed_subset(*self._skinning, root, rotations)
        if rows is not None:
            wanted = np.zeros(len(x), dtype=bool)
            wanted[rows] = True
            facing = facing[wanted[facing]]
        if depth_m is not None:
            depth, camera = _depth_image(depth_m, index.intrinsics)
            cut = cut_edges(depth) if silhouette is None else silhouette.cut
            facing = _unoccluded(x, facing, depth, *camera, np.inf, cut)
        distances = np.empty(len(facing))
        _nearest_points(
            x,
            facing,
            index._index,
            float(distance_upper_bound),
            distances,
            np.empty(len(facing), dtype=np.int64),
            np.full(len(x), -1, dtype=np.int64),
        )
        return facing, distances

    def penetration(self, pose: Pose) -> float:
        """Mean depth of the forearm and hand C vertices inside the torso (metres, see
        ``LocalOptParams.torso_radius_m``)."""
        root, rotations = _pose_arrays(pose)
        positions, _, x, _, _ = _posed_subset(*self._skinning, root, rotations)
        return torso_penetration(x, positions, self._limb_rows, self.params.torso_radius_m)

    def joint_positions(self, pose: Pose) -> np.ndarray:
        """(20, 3) float64 joint positions of ``pose`` (forward kinematics, as
        :meth:`depthpose.body.BodyModel.joint_positions`, in one numba call)."""
        root, rotations = _pose_arrays(pose)
        return _forward_kinematics(self._skinning[0], self._skinning[1], root, rotations)[0]

    def fit(
        self,
        pose: Pose,
        cloud: np.ndarray,
        index: CloudIndex | None = None,
        *,
        depth_m: np.ndarray | None = None,
        intrinsics: Intrinsics | None = None,
        silhouette: Silhouette | None = None,
    ) -> tuple[Pose, float]:
        """Refine ``pose`` against ``cloud`` by a few damped Gauss-Newton iterations (Sect. 3.1).

        Parameters
        ----------
        pose : Pose
            The start pose (the previous frame's, or a database pose).
        cloud : (n, 3) float
            Camera-frame points in metres.
        index : CloudIndex or None
            The nearest-neighbour index of ``cloud`` (built when not given, in ``intrinsics``
            if given; pass it to share it between fits).
        depth_m, intrinsics : (H, W) float and Intrinsics, optional
            The depth image the cloud came from (metres, 0 = no reading) and its camera:
            C vertices hidden behind nearer readings (``occlusion_margin_m``) or beyond an
            image edge that cuts the body (:func:`cut_edges`) are left out.
        silhouette : Silhouette, optional
            The frame's silhouette (of ``depth_m``): C vertices off it are pulled back
            towards it (``silhouette_weight``).

        Returns
        -------
        pose : Pose
            The refined pose, within the joint limits.
        residual : float
            The mean model -> cloud correspondence distance before the last step
            (metres; inf when no step was taken).
        """
        root, rotations = _pose_arrays(pose)
        cloud = np.ascontiguousarray(cloud, dtype=np.float64)
        if cloud.ndim != 2 or cloud.shape[1] != 3:
            raise ValueError(f"`cloud` must be (n, 3), got {cloud.shape}")
        if (depth_m is None) != (intrinsics is None):
            raise ValueError("`depth_m` and `intrinsics` go together")
        depth, camera = (
            (_NO_DEPTH, (1.0, 1.0, 0.0, 0.0))
            if depth_m is None or intrinsics is None
            else _depth_image(depth_m, intrinsics)
        )
        if index is None:
            index = CloudIndex(cloud, intrinsics)
        elif len(index) != len(cloud):
            raise ValueError(f"`index` holds {len(index)} points, `cloud` {len(cloud)}")
        residual = _fit(
            root,
            rotations,
            self._skinning,
            self._model,
            index._index,
            self._samples(index.cloud),
            *self._evidence(depth, camera, silhouette),
            self.params.iterations,
            self._options,
        )
        return Pose(root, rotations), residual

    @property
    def _options(self) -> tuple:
        p = self.params
        return (
            p.max_correspondence_m,
            p.robust_scale_m,
            p.cloud_weight,
            p.damping,
            p.stiffness,
            p.occlusion_margin_m,
            p.tolerance_m,
            p.silhouette_weight,
            p.silhouette_scale_m,
            p.uncovered_weight,
            p.uncovered_scale_m,
            p.cover_spacing_m,
        )

    def _evidence(
        self, depth: np.ndarray, camera: tuple, silhouette: Silhouette | None
    ) -> tuple[np.ndarray, tuple, tuple, tuple]:
        """(depth, silhouette, collision, camera), the arguments of `_pairs` and `_fit` that
        describe the frame."""
        if silhouette is None:
            frame = np.array([0, 0, *depth.shape, *cut_edges(depth)], dtype=np.int64)
            outline = (_NO_NEAREST, frame, camera)
        else:
            outline = (silhouette.nearest, silhouette.frame, silhouette.camera)
        collision = (self._limb_rows, self.params.torso_radius_m, self.params.penetration_weight)
        return depth, outline, collision, camera

    def _samples(self, cloud: np.ndarray) -> np.ndarray:
        """(s, 3) the cloud points of the cloud -> model term: every n-th point."""
        n = self.params.cloud_samples
        if n == 0:
            return np.zeros((0, 3))
        return np.ascontiguousarray(cloud[:: max(1, len(cloud) // n)])


_NO_DEPTH = np.zeros((0, 0), dtype=np.float32)
_NO_NEAREST = np.full((1, 1, 2), -1, dtype=np.int32)  # no silhouette: no silhouette pairs


def _depth_image(depth_m: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """A depth image checked against its camera, contiguous, and the camera's (fx, fy, cx, cy)."""
    if np.shape(depth_m) != intrinsics.shape:
        raise ValueError(f"`depth_m` must be {intrinsics.shape} for its camera, got {np.shape(depth_m)}")
    return (
        np.ascontiguousarray(depth_m),
        (float(intrinsics.fx), float(intrinsics.fy), float(intrinsics.cx), float(intrinsics.cy)),
    )


def _pose_arrays(pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """Fresh contiguous float64 copies of a pose's root position and rotations, checked."""
    root = np.array(pose.root_position, dtype=np.float64)
    if root.shape != (3,):
        raise ValueError(f"`pose.root_position` must be (3,), got {root.shape}")
    return root, _rotations_array(pose.rotations, "pose.rotations")


def _rotations_array(rotations: np.ndarray, name: str) -> np.ndarray:
    out = np.array(rotations, dtype=np.float64)
    if out.shape != (N_JOINTS, 3, 3):
        raise ValueError(f"`{name}` must be ({N_JOINTS}, 3, 3), got {out.shape}")
    return out


def _padded_nonzero(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the columns of the nonzero entries (ascending, padded with 0) and their count."""
    nonzero = values != 0
    count = nonzero.sum(axis=1)
    columns = np.zeros((len(values), max(int(count.max(initial=0)), 1)), dtype=np.int64)
    for row, cols in enumerate(nonzero):
        found = np.flatnonzero(cols)
        columns[row, : len(found)] = found
    return columns, count.astype(np.int64)


def _elimination_order(subtree_weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Cholesky order of the 63 parameters and the envelope of each row of the factor.

    Parameters
    ----------
    subtree_weight : (k, 20) float64
        Per C vertex, its skinning weight on each joint's subtree.

    Returns
    -------
    order : (63,) int64
        The joints leaves first (the reverse of the parent-first joint order), then the
        translation.
    first : (63,) int64
        Per row (in that order), the first column of ``J^T J`` that can be nonzero: two
        joints couple when some vertex moves with both (an ancestor and a descendant, or
        two branches blended on one vertex), the translation with everything.
    """
    joint_of = np.concatenate([np.full(3, -1), np.repeat(np.arange(N_JOINTS), 3)])  # -1: translation
    order = np.concatenate([(3 + 3 * np.arange(N_JOINTS)[::-1, None] + np.arange(3)).ravel(), np.arange(3)])
    moves = (subtree_weight != 0).astype(np.int64)
    related = np.ones((N_JOINTS + 1, N_JOINTS + 1), dtype=bool)  # index -1: the translation
    related[:N_JOINTS, :N_JOINTS] = (moves.T @ moves > 0) | np.eye(N_JOINTS, dtype=bool)
    coupled = related[joint_of[order][:, None], joint_of[order][None, :]]
    first = np.argmax(coupled, axis=1).astype(np.int64)  # coupled[i, i] holds: j <= i
    return order.astype(np.int64), first


def _vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (outward for MakeHuman's counter-clockwise faces)."""
    v0, v1, v2 = (vertices[triangles[:, k]] for k in range(3))
    face = np.cross(v1 - v0, v2 - v0)
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, triangles[:, k], face)
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
