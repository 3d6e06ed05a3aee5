"""Skeleton definitions: HumanML3D's SMPL-22 (``t2m``) and KIT-ML's 21 joints (``kit``).

Values follow HumanML3D's ``paramUtil.py`` and the motion-representation notebook
(REFERENCE §1.1, §1.7). Parents are derived from the kinematic chains exactly as
HumanML3D's ``Skeleton`` does (parent of chain[j] is chain[j-1]).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SkeletonDef:
    """A skeleton as the HumanML3D feature code sees it."""

    name: str
    joint_names: tuple[str, ...]
    raw_offsets: np.ndarray  # (J, 3) unit axis direction of each bone in the rest pose
    kinematic_chains: tuple[tuple[int, ...], ...]
    fps: float
    feet_thre: float
    l_idx1: int  # the two lower-leg joints whose bone lengths set the uniform scale
    l_idx2: int
    fid_l: tuple[int, int]  # left foot joints (ankle, toe) for contacts
    fid_r: tuple[int, int]
    face_joint_indx: tuple[int, int, int, int]  # r_hip, l_hip, r_shoulder, l_shoulder
    min_frames: int  # shortest clip kept by the datasets (at ``fps``)
    max_frames: int
    metres_per_unit: float = 1.0  # joint positions' unit: HumanML3D metres, KIT-ML millimetres

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def parents(self) -> np.ndarray:
        parents = np.full(self.num_joints, -1, dtype=np.int64)
        for chain in self.kinematic_chains:
            for j in range(1, len(chain)):
                parents[chain[j]] = chain[j - 1]
        return parents

    @property
    def feature_dim(self) -> int:
        j = self.num_joints
        return 4 + (j - 1) * 3 + (j - 1) * 6 + j * 3 + 4

    def index(self, joint_name: str) -> int:
        try:
            return self.joint_names.index(joint_name)
        except ValueError:
            raise KeyError(f"skeleton {self.name!r} has no joint {joint_name!r}") from None


SMPL22_JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "L_hip", "R_hip", "spine1", "L_knee", "R_knee", "spine2", "L_ankle",
    "R_ankle", "spine3", "L_foot", "R_foot", "neck", "L_collar", "R_collar", "head",
    "L_shoulder", "R_shoulder", "L_elbow", "R_elbow", "L_wrist", "R_wrist",
)  # fmt: skip

T2M_RAW_OFFSETS = np.array(
    [
        [0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, -1, 0], [0, 1, 0],
        [0, -1, 0], [0, -1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [0, 1, 0], [1, 0, 0],
        [-1, 0, 0], [0, 0, 1], [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0],
        [0, -1, 0],
    ],
    dtype=np.float64,
)  # fmt: skip
T2M_RAW_OFFSETS.setflags(write=False)

T2M_KINEMATIC_CHAIN: tuple[tuple[int, ...], ...] = (
    (0, 2, 5, 8, 11),
    (0, 1, 4, 7, 10),
    (0, 3, 6, 9, 12, 15),
    (9, 14, 17, 19, 21),
    (9, 13, 16, 18, 20),
)

# Left/right pairs swapped by HumanML3D's mirroring (REFERENCE §1.2).
T2M_RIGHT_JOINTS: tuple[int, ...] = (2, 5, 8, 11, 14, 17, 19, 21)
T2M_LEFT_JOINTS: tuple[int, ...] = (1, 4, 7, 10, 13, 16, 18, 20)

T2M = SkeletonDef(
    name="t2m",
    joint_names=SMPL22_JOINT_NAMES,
    raw_offsets=T2M_RAW_OFFSETS,
    kinematic_chains=T2M_KINEMATIC_CHAIN,
    fps=20.0,
    feet_thre=0.002,
    l_idx1=5,
    l_idx2=8,
    fid_l=(7, 10),
    fid_r=(8, 11),
    face_joint_indx=(2, 1, 17, 16),
    min_frames=40,
    max_frames=196,
)

# KIT-ML: joint names are not in the reference code; roles are known from its constants.
KIT_JOINT_NAMES: tuple[str, ...] = (
    "root", "BP", "BT", "BLN", "BUN", "RS", "RE", "RW", "LS", "LE", "LW",
    "RH", "RK", "RA", "RMrot", "RF", "LH", "LK", "LA", "LMrot", "LF",
)  # fmt: skip

KIT_RAW_OFFSETS = np.array(
    [
        [0, 0, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0], [1, 0, 0], [0, -1, 0],
        [0, -1, 0], [-1, 0, 0], [0, -1, 0], [0, -1, 0], [1, 0, 0], [0, -1, 0], [0, -1, 0],
        [0, 0, 1], [0, 0, 1], [-1, 0, 0], [0, -1, 0], [0, -1, 0], [0, 0, 1], [0, 0, 1],
    ],
    dtype=np.float64,
)  # fmt: skip
KIT_RAW_OFFSETS.setflags(write=False)

KIT_KINEMATIC_CHAIN: tuple[tuple[int, ...], ...] = (
    (0, 11, 12, 13, 14, 15),
    (0, 16, 17, 18, 19, 20),
    (0, 1, 2, 3, 4),
    (3, 5, 6, 7),
    (3, 8, 9, 10),
)

KIT = SkeletonDef(
    name="kit",
    joint_names=KIT_JOINT_NAMES,
    raw_offsets=KIT_RAW_OFFSETS,
    kinematic_chains=KIT_KINEMATIC_CHAIN,
    fps=12.5,
    feet_thre=0.05,
    l_idx1=17,
    l_idx2=18,
    fid_l=(19, 20),
    fid_r=(14, 15),
    face_joint_indx=(11, 16, 5, 8),
    min_frames=24,
    max_frames=196,
    metres_per_unit=0.001,
)

SKELETONS: dict[str, SkeletonDef] = {"t2m": T2M, "kit": KIT}


def get_skeleton(name: str | SkeletonDef) -> SkeletonDef:
    """Return a skeleton by name (``"t2m"`` or ``"kit"``)."""
    if isinstance(name, SkeletonDef):
        return name
    try:
        return SKELETONS[name]
    except KeyError:
        raise ValueError(f"skeleton={name!r}: unknown skeleton, expected one of {sorted(SKELETONS)}") from None
