"""Name-mapping presets from source rigs to HumanML3D's 22 SMPL joints.

HumanML3D's joints are SMPL body-model joints fitted to markers (AMASS), not the joints of
any mocap rig, so no rig maps onto them exactly. Each preset picks, for every SMPL joint,
one source point or a point on the segment between two source points (``Point(a, b, t)`` =
``a + t * (b - a)``). The choices aim at SMPL's proportions, measured on HumanML3D's
template (``000021`` frame 0) relative to the shoulder joints: pelvis about 0.43 m below
them and about 0.09 m above the hip joints, spine1/spine2/spine3 about 0.31/0.17/0.11 m
below, collars at shoulder height about 0.08 m from the midline, neck about 0.10 m and
head about 0.18 m above, foot = toe base about 0.12 m in front of the ankle. What matters
most downstream is the *direction* of each bone: HumanML3D's ``uniform_skeleton`` keeps
directions and replaces lengths by the template's.

Each preset also states its length unit, whether frame 0 is an added T-pose, and repairs of
known defects of the files (see ``CMU_MB``).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from mdd_core.skeleton import SMPL22_JOINT_NAMES

CMU_ASF_UNIT_M = 0.0254 / 0.45  # ``:units length 0.45``: 1 unit = 1/0.45 inch


class UnknownRigError(ValueError):
    """No preset maps the rig's joints; the message names the SMPL joints left unmapped."""


@dataclass(frozen=True)
class Point:
    """A source point, or ``a + t * (b - a)`` when ``b`` is given."""

    a: str
    b: str | None = None
    t: float = 0.0

    def names(self) -> tuple[str, ...]:
        return (self.a,) if self.b is None else (self.a, self.b)

    def __str__(self) -> str:
        return self.a if self.b is None else f"lerp({self.a}, {self.b}, {self.t:g})"


@dataclass(frozen=True)
class RigPreset:
    """How to read one rig as SMPL-22.

    Attributes:
        name: preset id (``rig=`` argument).
        description: the rig in words.
        joints: SMPL joint name -> source point, for all 22 joints.
        signature: extra source names that must exist for auto-detection (to tell apart
            rigs that share names, e.g. CMU MotionBuilder vs Mixamo).
        prefix: regex stripped from source names before matching (``mixamorig:`` etc.).
        unit_m: metres per file unit; None = infer from the figure's height.
        tpose_frame0: frame 0 is an added T-pose (not part of the take) and is dropped.
        offset_repairs: BVH joint -> joint whose OFFSET it takes when its own is zero.
        notes: why the choices are what they are.
        up_axis: the exporter's up axis (``+y``) when the preset is one dataset's and every take of it
            is known to be so; None = inferred from each take.
    """

    name: str
    description: str
    joints: dict[str, Point]
    signature: tuple[str, ...] = ()
    prefix: str = ""
    unit_m: float | None = None
    tpose_frame0: bool = False
    offset_repairs: dict[str, str] = field(default_factory=dict)
    notes: str = ""
    up_axis: str | None = None

    def __post_init__(self) -> None:
        if set(self.joints) != set(SMPL22_JOINT_NAMES):
            raise ValueError(f"rig preset {self.name!r} must map exactly the 22 SMPL joints")

    def canonical(self, name: str) -> str:
        return re.sub(self.prefix, "", name) if self.prefix else name

    def required(self) -> set[str]:
        names = {n for p in self.joints.values() for n in p.names()}
        return names | set(self.signature)

    def unmapped(self, source_names: Sequence[str]) -> list[str]:
        """SMPL joints whose source points are missing from ``source_names``."""
        have = {self.canonical(n) for n in source_names}
        return [j for j in SMPL22_JOINT_NAMES if not set(self.joints[j].names()) <= have]

    def unmapped_message(self, source_names: Sequence[str]) -> str:
        """``rig 'x' cannot map SMPL joint(s) L_knee (needs LeftLeg), ...`` ("" if all map)."""
        missing = self.unmapped(source_names)
        return _unmapped_message(self, missing) if missing else ""

    def matches(self, source_names: Sequence[str]) -> bool:
        have = {self.canonical(n) for n in source_names}
        return self.required() <= have

    def to_smpl22(self, positions: np.ndarray, source_names: Sequence[str]) -> np.ndarray:
        """(T, P, 3) source points -> (T, 22, 3) SMPL joints, in the same units."""
        index = {self.canonical(n): i for i, n in enumerate(source_names)}
        missing = self.unmapped(source_names)
        if missing:
            raise UnknownRigError(_unmapped_message(self, missing))
        out = np.empty(positions.shape[:1] + (len(SMPL22_JOINT_NAMES), 3), dtype=np.float64)
        for k, joint in enumerate(SMPL22_JOINT_NAMES):
            p = self.joints[joint]
            a = positions[:, index[p.a]]
            out[:, k] = a if p.b is None else a + p.t * (positions[:, index[p.b]] - a)
        return out


def _unmapped_message(preset: RigPreset, missing: list[str]) -> str:
    parts = [f"{j} (needs {' and '.join(preset.joints[j].names())})" for j in missing]
    return f"rig {preset.name!r} cannot map SMPL joint(s) {', '.join(parts)}"


def _mirror(side: dict[str, Point], swap: Callable[[str], str]) -> dict[str, Point]:
    """Right-side SMPL points from left-side ones, renaming source joints with ``swap``."""
    return {k.replace("L_", "R_"): Point(swap(p.a), None if p.b is None else swap(p.b), p.t) for k, p in side.items()}


def _swap_prefix(left: str, right: str) -> Callable[[str], str]:
    return lambda name: right + name[len(left) :] if name.startswith(left) else name


def _swap_suffix(left: str, right: str) -> Callable[[str], str]:
    return lambda name: name[: -len(left)] + right if name.endswith(left) else name


# CMU Acclaim skeleton: points are bones' start joints (asf_amc.py), plus head_end.
# Measured on 02.asf rest pose, relative to the shoulder joints (lhumerus, 0.40 m above
# root): root -0.40, upperback -0.28, thorax -0.17, lowerneck -0.05, upperneck +0.04,
# head +0.13, head_end +0.22; hips 0.10 m below root, 0.09 m out.
_CMU_ASF_CENTRE = {
    "pelvis": Point("root"),
    "spine1": Point("upperback"),
    "spine2": Point("thorax"),
    "spine3": Point("thorax", "lowerneck", 0.5),
    "neck": Point("upperneck", "head", 0.5),
    "head": Point("head", "head_end", 0.5),
}
_CMU_ASF_LEFT = {
    "L_hip": Point("lfemur"),
    "L_knee": Point("ltibia"),
    "L_ankle": Point("lfoot"),
    "L_foot": Point("ltoes"),
    "L_collar": Point("lclavicle", "lhumerus", 0.4),
    "L_shoulder": Point("lhumerus"),
    "L_elbow": Point("lradius"),
    "L_wrist": Point("lwrist"),
}
_CMU_NOTES = (
    "pelvis = root (0.10 m above the hip joints, as SMPL's pelvis is about 0.09 m above its hips); "
    "spine1 = upperback, spine2 = thorax, spine3 = midpoint of thorax and lowerneck (the base of the neck); "
    "neck = midpoint of upperneck and head; head = midpoint of head and its end (CMU's head bone starts low, "
    "at the top of the neck); collar = 40% along the clavicle from the neck base to the shoulder; "
    "foot = toe base (start of the toes bone)."
)


def _rename(points: dict[str, Point], table: dict[str, str]) -> dict[str, Point]:
    def ren(name: str | None) -> str | None:
        return None if name is None else table[name]

    return {k: Point(ren(p.a), ren(p.b), p.t) for k, p in points.items()}


_CMU_ASF_JOINTS = _CMU_ASF_CENTRE | _CMU_ASF_LEFT | _mirror(_CMU_ASF_LEFT, _swap_prefix("l", "r"))

CMU_ASF = RigPreset(
    name="cmu_asf",
    description="CMU Acclaim ASF/AMC skeleton (31 bones: root, lhipjoint ... rthumb)",
    joints=_CMU_ASF_JOINTS,
    signature=("lhipjoint", "lowerback"),
    unit_m=CMU_ASF_UNIT_M,
    up_axis="+y",  # Acclaim ASF/AMC is Y-up (CMU, HDM05), also in takes that lie down throughout
    notes=_CMU_NOTES + " Units come from the ASF ':units length' line.",
)

# cgspeed BVH joints named after the ASF bones they rotate (shared/data/README.md).
_MB_NAMES = {
    "root": "Hips", "upperback": "Spine", "thorax": "Spine1", "lowerneck": "Neck", "upperneck": "Neck1",
    "head": "Head", "head_end": "Head_end",
    "lfemur": "LeftUpLeg", "ltibia": "LeftLeg", "lfoot": "LeftFoot", "ltoes": "LeftToeBase",
    "lclavicle": "LeftShoulder", "lhumerus": "LeftArm", "lradius": "LeftForeArm", "lwrist": "LeftHand",
    "rfemur": "RightUpLeg", "rtibia": "RightLeg", "rfoot": "RightFoot", "rtoes": "RightToeBase",
    "rclavicle": "RightShoulder", "rhumerus": "RightArm", "rradius": "RightForeArm", "rwrist": "RightHand",
}  # fmt: skip
_MAX_NAMES = {
    "root": "Hips", "upperback": "Chest", "thorax": "Chest2", "lowerneck": "lowerneck", "upperneck": "Neck",
    "head": "Head", "head_end": "Head_end",
    "lfemur": "LeftHip", "ltibia": "LeftKnee", "lfoot": "LeftAnkle", "ltoes": "LeftToe",
    "lclavicle": "LeftCollar", "lhumerus": "LeftShoulder", "lradius": "LeftElbow", "lwrist": "LeftWrist",
    "rfemur": "RightHip", "rtibia": "RightKnee", "rfoot": "RightAnkle", "rtoes": "RightToe",
    "rclavicle": "RightCollar", "rhumerus": "RightShoulder", "rradius": "RightElbow", "rwrist": "RightWrist",
}  # fmt: skip
_THORAX_REPAIR_NOTE = (
    " Repair: the cgspeed conversion drops the thorax bone's length (the neck and both clavicles sit at the "
    "thorax joint with OFFSET 0, about 0.12 m too low, and spine3/neck would collapse). Their OFFSET is set to "
    "the thorax joint's own OFFSET (the upperback vector, within 0.5% of the thorax length in CMU's ASF files); "
    "checked against the AMC of the same take."
)

CMU_MB = RigPreset(
    name="cmu_mb",
    description="CMU cgspeed MotionBuilder-friendly BVH (31 joints, Hips ... RThumb)",
    joints=_rename(_CMU_ASF_JOINTS, _MB_NAMES),
    signature=("LHipJoint", "LowerBack", "Neck1"),
    unit_m=CMU_ASF_UNIT_M,
    tpose_frame0=True,
    offset_repairs={"Neck": "Spine1", "LeftShoulder": "Spine1", "RightShoulder": "Spine1"},
    notes=_CMU_NOTES + " Same points as the ASF preset; ASF units; frame 0 is an added T-pose." + _THORAX_REPAIR_NOTE,
)

CMU_MAX = RigPreset(
    name="cmu_max",
    description="CMU cgspeed 3dsMax-friendly BVH (31 joints, Hips ... RThumb)",
    joints=_rename(_CMU_ASF_JOINTS, _MAX_NAMES),
    signature=("LHipJoint", "lowerback", "Chest2"),
    unit_m=CMU_ASF_UNIT_M,
    tpose_frame0=False,
    offset_repairs={"lowerneck": "Chest2", "LeftCollar": "Chest2", "RightCollar": "Chest2"},
    notes=_CMU_NOTES + " Same points as the ASF preset; ASF units; no T-pose frame." + _THORAX_REPAIR_NOTE,
)

_AMC2BVH_NAMES = {name: name for name in _MB_NAMES} | {"root": "hip"}
CMU_AMC2BVH = RigPreset(
    name="cmu_amc2bvh",
    description="CMU BVH converted with ASF bone names (root 'hip', lhipjoint, lfemur, ...); e.g. bvh_daz 16_01, 16_02",
    joints=_rename(_CMU_ASF_JOINTS, _AMC2BVH_NAMES),
    signature=("lhipjoint", "lowerback"),
    unit_m=CMU_ASF_UNIT_M,
    up_axis="+y",  # Acclaim ASF/AMC is Y-up (CMU, HDM05), also in takes that lie down throughout
    tpose_frame0=False,
    offset_repairs={"lowerneck": "thorax", "lclavicle": "thorax", "rclavicle": "thorax"},
    notes=_CMU_NOTES + " Same points as the ASF preset; ASF units; no T-pose frame (the header's 30 fps is "
    "amc2bvh's default, the true rate is in fps.tsv)." + _THORAX_REPAIR_NOTE,
)

_DAZ_LEFT = {
    "L_hip": Point("lThigh"),
    "L_knee": Point("lShin"),
    "L_ankle": Point("lFoot"),
    "L_foot": Point("lFoot_end"),
    "L_collar": Point("lCollar", "lShldr", 0.5),
    "L_shoulder": Point("lShldr"),
    "L_elbow": Point("lForeArm"),
    "L_wrist": Point("lHand"),
}
CMU_DAZ = RigPreset(
    name="cmu_daz",
    description="CMU cgspeed Daz-friendly BVH (43 joints: hip, abdomen, chest, ... lFoot)",
    joints={
        "pelvis": Point("hip", "abdomen", 0.6),
        "spine1": Point("abdomen", "chest", 0.3),
        "spine2": Point("chest", "neck", 0.2),
        "spine3": Point("chest", "neck", 0.45),
        "neck": Point("neck", "head", 0.7),
        "head": Point("head"),
    }
    | _DAZ_LEFT
    | _mirror(_DAZ_LEFT, _swap_prefix("l", "r")),
    signature=("lButtock", "rButtock"),
    unit_m=0.01,
    tpose_frame0=True,
    notes=(
        "The motion is retargeted onto one fixed Daz figure (about 1.6 m tall whatever the subject), so joints "
        "differ from the AMC skeleton of the same take by several cm. The root 'hip' sits 2.6 units below the "
        "thighs, so pelvis = 60% of the way from hip to abdomen (about 10 units above the hip joints, like CMU's "
        "root). The Daz spine joints sit lower than CMU's: spine1/spine2/spine3/neck are placed 30% from abdomen "
        "to chest, 20% and 45% from chest to neck, and 70% from neck to head, the points on those segments "
        "closest to the AMC preset's joints on take 02_03 (mean distance 75 -> 66 mm). Collar = midpoint of "
        "collar and shoulder joints; foot = the foot's End Site (the figure has no toe joint; its End Site lies "
        "at the ball of the foot). Units: about 1 cm of the Daz figure (translations are 5.2-5.5x CMU ASF units, "
        "not an exact conversion), "
        "so metres = value * 0.01; frame 0 is an added T-pose."
    ),
)

_BANDAI_LEFT = {
    "L_hip": Point("UpperLeg_L"),
    "L_knee": Point("LowerLeg_L"),
    "L_ankle": Point("Foot_L"),
    "L_foot": Point("Toes_L"),
    "L_collar": Point("Shoulder_L"),
    "L_shoulder": Point("UpperArm_L"),
    "L_elbow": Point("LowerArm_L"),
    "L_wrist": Point("Hand_L"),
}
BANDAI_NAMCO = RigPreset(
    name="bandai_namco",
    description="Bandai Namco Research Motion Dataset (22 joints, joint_Root ... Toes_R)",
    joints={
        "pelvis": Point("Hips", "Spine", 0.4),
        "spine1": Point("Spine"),
        "spine2": Point("Chest"),
        "spine3": Point("Chest", "Neck", 0.33),
        "neck": Point("Neck"),
        "head": Point("Head"),
    }
    | _BANDAI_LEFT
    | _mirror(_BANDAI_LEFT, _swap_suffix("_L", "_R")),
    signature=("joint_Root",),
    unit_m=0.01,
    notes=(
        "'Hips' is only about 2.5 cm above the hip joints, so pelvis = 40% of the way from Hips to Spine "
        "(about 9 cm above them, like SMPL). spine3 = a third of the way from Chest to Neck; the head's End "
        "Site is zero in some files, so head = Head. joint_Root (on the floor) is not used. Centimetres, 30 fps."
    ),
)

_MIXAMO_LEFT = {
    "L_hip": Point("LeftUpLeg"),
    "L_knee": Point("LeftLeg"),
    "L_ankle": Point("LeftFoot"),
    "L_foot": Point("LeftToeBase"),
    "L_collar": Point("LeftShoulder"),
    "L_shoulder": Point("LeftArm"),
    "L_elbow": Point("LeftForeArm"),
    "L_wrist": Point("LeftHand"),
}
MIXAMO = RigPreset(
    name="mixamo",
    description="Mixamo rig (mixamorig:Hips, Spine, Spine1, Spine2, Neck, Head, Left*/Right*)",
    joints={
        "pelvis": Point("Hips"),
        "spine1": Point("Spine"),
        "spine2": Point("Spine1"),
        "spine3": Point("Spine2"),
        "neck": Point("Neck"),
        "head": Point("Head"),
    }
    | _MIXAMO_LEFT
    | _mirror(_MIXAMO_LEFT, _swap_prefix("Left", "Right")),
    prefix=r"^mixamorig\d*[:_]",
    notes=(
        "One-to-one: the Mixamo rig has three spine joints like SMPL. Name prefixes 'mixamorig:', "
        "'mixamorig1:', 'mixamorig_' or none are accepted. Units vary between exports (cm, or m after "
        "a 0.01 scale), so they are inferred from the figure's height."
    ),
)

PRESETS: dict[str, RigPreset] = {
    p.name: p for p in (CMU_ASF, CMU_MB, CMU_MAX, CMU_AMC2BVH, CMU_DAZ, BANDAI_NAMCO, MIXAMO)
}

# ACCAD (Ohio State) "Male1" BVH set: MotionBuilder-style names with a 'ToSpine' joint and one spine joint
# fewer than Mixamo (no Spine2). Heights below the shoulder joints (LeftArm), measured on Male1_A1_Stand
# frame 0: Hips -0.445 m (only 0.06 m above the hip joints, LeftUpLeg -0.507), Spine -0.339, Spine1 -0.138,
# Neck +0.126, Head +0.213, head End Site +0.375; the figure is about 1.87 m to the top of the head.
_ACCAD_LEFT = _MIXAMO_LEFT
ACCAD = RigPreset(
    name="accad",
    description="ACCAD Motion Capture Lab BVH, e.g. its 'Male1' set (22 joints: Hips, ToSpine, Spine, Spine1, ...)",
    joints={
        "pelvis": Point("Hips", "Spine", 0.2),
        "spine1": Point("Spine", "Spine1", 0.15),
        "spine2": Point("Spine", "Spine1", 0.85),
        "spine3": Point("Spine1", "Neck", 0.1),
        "neck": Point("Neck"),
        "head": Point("Head"),
    }
    | _ACCAD_LEFT
    | _mirror(_ACCAD_LEFT, _swap_prefix("Left", "Right")),
    signature=("ToSpine",),
    unit_m=0.01,
    up_axis="+y",  # Male1 crawls and lies through whole takes, where the inference would turn it
    notes=(
        "pelvis = 20% of the way from Hips to Spine (about 0.08 m above the hip joints, like SMPL's 0.09 m); "
        "spine1/spine2/spine3 = 15% and 85% from Spine to Spine1 and 10% from Spine1 to Neck (0.31, 0.17 and "
        "0.11 m below the shoulders, SMPL's heights); neck = Neck, head = Head; collar = LeftShoulder. "
        "Centimetres; 30 fps as the header says; Y up, facing +Z with the left side at +X; no T-pose frame."
    ),
)
PRESETS[ACCAD.name] = ACCAD


def get_rig(rig: str | RigPreset) -> RigPreset:
    """A preset by name, or ``rig`` itself if it is a :class:`RigPreset`."""
    if isinstance(rig, RigPreset):
        return rig
    try:
        return PRESETS[rig]
    except KeyError:
        raise ValueError(f"rig={rig!r}: unknown rig preset, expected one of {sorted(PRESETS)}") from None


def detect_rig(source_names: Sequence[str], source: str = "this file") -> RigPreset:
    """The preset whose required joint names are all present (the most specific one wins).

    Raises:
        UnknownRigError: no preset matches; the message names the closest preset and the
            SMPL joints it could not map (with the source names they need).
    """
    found = [p for p in PRESETS.values() if p.matches(source_names)]
    if found:
        return max(found, key=lambda p: len(p.required()))

    def score(p: RigPreset) -> tuple[int, int]:
        have = {p.canonical(n) for n in source_names}
        return (22 - len(p.unmapped(source_names)), len(p.required() & have))

    best = max(PRESETS.values(), key=score)
    missing = best.unmapped(source_names)
    if missing:
        detail = _unmapped_message(best, missing)
    else:
        have = {best.canonical(n) for n in source_names}
        detail = f"rig {best.name!r} also needs joint(s) {', '.join(sorted(set(best.signature) - have))}"
    raise UnknownRigError(
        f"{source}: unknown rig (joints {', '.join(list(source_names)[:8])}{', ...' if len(source_names) > 8 else ''});"
        f" closest preset: {detail}; pass rig= with a preset ({', '.join(PRESETS)}) or a RigPreset"
    )
