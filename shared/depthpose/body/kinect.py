"""The Kinect SDK's joints on the body model: where the joints that carry its names lie.

depthpose names its 20 joints as the Kinect SDK v1 does, and its output should mean the
same places.  The kinematic chain is the CMU/MakeHuman rig's (:mod:`depthpose.body.model`):
HipCenter is the pelvis's centre between the hip joints, the hips are the thigh bones'
heads, the knees the knees' centres.  The Kinect SDK (Shotton et al., CVPR 2011) puts some
joints elsewhere: its HipCenter sits about 15 cm higher, near the top of the pelvis; its hip
joints 9-10 cm higher and closer together, its knees and ankles 5-7 cm higher along the
legs; its ShoulderCenter and Head 4 cm higher.  :data:`KINECT_OFFSETS_M` holds those
definitional offsets, one vector per joint in the frame of the joint's own bone (the bone
parent -> joint as posed; the root's frame for HipCenter), for a body of
:data:`REFERENCE_STATURE_M`, scaled with the body's stature.

Measured on real Kinect v1 depth with the Kinect SDK's skeleton (UTD-MHAD, subject 1, all
27 actions x 4 trials; ``depthpose bench real --measure-offsets``): the median over frames of
``G_j^T (kinect_j - ours_j)``, ``G_j`` the global rotation of joint ``j``'s bone in our fit,
over the frames where the joint is within 25 cm.  Subject 2 is held out: the benchmark
reports it apart; on its frames these offsets bring the joints from 117.6 to 95.2 mm of the
SDK's on average (HipCenter 143 -> 52 mm, the hips 115 / 94 -> 46 / 50, the knees 93 / 91 ->
56 / 49; measured with the offsets estimated on the other subject's frames, both ways).  The
elbows, hands and wrists keep offset 0: what separates ours from the SDK's there is the fit,
not a definition (an offset estimated at the hands and wrists does not bring them nearer on
the other subject; the one at the elbows, 2-5 cm outwards, would put a simulated actor's
elbow outside its arm).  Simulated recordings carry these same joints as ground
truth, so a simulated actor and the tracker's output mean the same places.
"""

from __future__ import annotations

import numpy as np

from depthpose.skeleton import JOINT_INDEX, N_JOINTS

#: The stature (sole to the top of the head at rest) the offsets are given for: the MakeHuman
#: base mesh's and its proxies' (1.663 m).
REFERENCE_STATURE_M = 1.663

_OFFSETS_MM: dict[str, tuple[float, float, float]] = {
    # joint: (left, up, forward) in the frame of the joint's bone at rest, millimetres
    "HipCenter": (-30, 149, 18),
    "Spine": (-32, 6, -28),
    "ShoulderCenter": (-19, 38, -20),
    "Head": (-23, 37, 21),
    "ShoulderLeft": (-28, -14, -27),
    "ShoulderRight": (-11, -12, -20),
    "HipLeft": (-61, 99, 23),
    "KneeLeft": (-29, 51, -38),
    "AnkleLeft": (-33, 63, 19),
    "FootLeft": (3, 28, -88),
    "HipRight": (6, 91, 26),
    "KneeRight": (-5, 58, -42),
    "AnkleRight": (-14, 69, 31),
    "FootRight": (-22, 23, -50),
}


def _offsets_array() -> np.ndarray:
    out = np.zeros((N_JOINTS, 3))
    for name, value in _OFFSETS_MM.items():
        out[JOINT_INDEX[name]] = np.asarray(value) / 1000.0
    return out


#: (20, 3) metres: the Kinect SDK's joint less the rig's, in each joint's bone frame.
KINECT_OFFSETS_M: np.ndarray = _offsets_array()


def kinect_joints(
    positions: np.ndarray, global_rotations: np.ndarray, *, stature_m: float = REFERENCE_STATURE_M
) -> np.ndarray:
    """The joints as the Kinect SDK places them, from the rig's joints of a pose.

    Parameters
    ----------
    positions : (..., 20, 3) float
        The rig's joint positions (forward kinematics).
    global_rotations : (..., 20, 3, 3) float
        The joints' global rotations (the same forward kinematics).
    stature_m : float
        The body's stature at rest; the offsets scale with it.

    Returns
    -------
    (..., 20, 3) float64
    """
    positions = np.asarray(positions, dtype=np.float64)
    offsets = KINECT_OFFSETS_M * (float(stature_m) / REFERENCE_STATURE_M)
    return positions + np.einsum("...jab,jb->...ja", np.asarray(global_rotations, dtype=np.float64), offsets)
