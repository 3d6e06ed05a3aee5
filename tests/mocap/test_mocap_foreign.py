"""Files from other people's exporters import upright, 1.4-2.1 m tall, feet on the floor, right duration.

Real files (``tests/data/mocap/foreign``, sources and licences in its LICENSE.md) and, for the
conventions no redistributable file was found for, skeletons built here with each exporter's
joint names, hierarchy quirks, units and up axis.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from mdd_core.errors import MotionFormatError
from mdd_core.mocap import import_file, read_bvh
from mdd_core.mocap.convert import figure_height
from mdd_core.mocap.humanoid import name_words, side_of
from mdd_core.skeleton import SMPL22_JOINT_NAMES

FOREIGN = Path(__file__).resolve().parents[1] / "data" / "mocap" / "foreign"
J = SMPL22_JOINT_NAMES.index
FEET = [J("L_ankle"), J("R_ankle"), J("L_foot"), J("R_foot")]


def _check_body(joints: np.ndarray, rows: int, fps: float, floor_tolerance_m: float = 0.1) -> None:
    """Upright, a person's height, feet on the floor, and as long as the file."""
    assert np.isfinite(joints).all()
    assert 1.4 <= figure_height(joints[0]) <= 2.1
    head, pelvis = joints[:, J("head"), 1], joints[:, J("pelvis"), 1]
    # the pelvis above the standing (lowest) foot: a dancer's kicking foot may pass it
    upright = (head > pelvis + 0.3) & (pelvis > joints[:, FEET, 1].min(1) + 0.3)
    assert upright.mean() > 0.9
    lowest = joints[:, FEET, 1].min(axis=1)  # per frame: the foot on the ground
    assert abs(float(np.median(lowest))) < floor_tolerance_m, float(np.median(lowest))
    assert len(joints) == int(np.floor((rows - 1) * 20.0 / fps + 1e-9)) + 1


REAL = [
    ("animated_drawings_rokoko_jesse_dance.bvh.xz", "mixamo", {}),
    ("bvh_matlab_optitrack_louise.bvh.xz", "auto", {}),
    ("bvh_matlab_neuron_milad.bvh.xz", "auto", {}),
    ("animated_drawings_fair1_dab.bvh.xz", "mixamo", {"unit": "from the error"}),
]


@pytest.mark.parametrize(("name", "rig", "options"), REAL, ids=[r[0].split(".")[0] for r in REAL])
def test_real_foreign_files(name: str, rig: str, options: dict) -> None:
    path = FOREIGN / name
    data = read_bvh(path)
    if options.get("unit") == "from the error":  # FAIR1: Z-up and 46.6 units tall; the error names the fix
        with pytest.raises(MotionFormatError) as info:
            import_file(path)
        match = re.search(r"--unit ([0-9.e-]+) makes it 1.75 m", str(info.value))
        assert match, str(info.value)
        options = {"unit": float(match.group(1))}
    result = import_file(path, **options)
    assert result.rig == rig
    # Rokoko's dance floats 10-19 cm above the floor in the file itself (its own root height)
    tolerance = 0.2 if "rokoko" in name else 0.1
    _check_body(result.joints, data.num_frames, data.header_fps, floor_tolerance_m=tolerance)
    assert any(n.startswith("up axis") for n in result.notes) and any(n.startswith("units:") for n in result.notes)


def test_fair1_is_z_up_and_the_floor_option_grounds_it() -> None:
    path = FOREIGN / "animated_drawings_fair1_dab.bvh.xz"
    result = import_file(path, unit=0.0375, floor=True)
    assert "up axis z (inferred" in " ".join(result.notes)
    assert float(result.joints[:, FEET, 1].min()) == pytest.approx(0.0, abs=1e-6)
    lying = import_file(path, unit=0.0375, up="y")  # forced wrong: the body lies along z
    assert not (lying.joints[:, J("head"), 1] > lying.joints[:, J("pelvis"), 1] + 0.3).mean() > 0.5


def test_optitrack_match_report_names_each_joint() -> None:
    result = import_file(FOREIGN / "bvh_matlab_optitrack_louise.bvh.xz")
    report = next(n for n in result.notes if n.startswith("matched by joint names"))
    for pair in ("pelvis <- Hips", "L_hip <- LeftHip", "L_knee <- LeftKnee", "L_ankle <- LeftAnkle",
                 "L_foot <- LeftAnkle_end", "L_collar <- LeftCollar", "L_shoulder <- LeftShoulder",
                 "L_elbow <- LeftElbow", "L_wrist <- LeftWrist", "neck <- Neck", "head <- Head"):  # fmt: skip
        assert pair in report, report


# --- skeletons built with each exporter's conventions -----------------------------------------
# part -> (parent part, offset in cm, Y up); '+' parts are mirrored to the right side
_TEMPLATE = {
    "neck": ("spine_top", (0, 8, 0)), "head": ("neck", (0, 10, 0)),
    "collar+": ("spine_top", (3, 5, 0)), "shoulder+": ("collar+", (14, 0, 0)), "elbow+": ("shoulder+", (28, 0, 0)),
    "wrist+": ("elbow+", (25, 0, 0)),
    "hip+": ("hips", (9, -5, 0)), "knee+": ("hip+", (0, -42, 0)), "ankle+": ("knee+", (0, -42, 0)),
    "toe+": ("ankle+", (0, -6, 13)),
}  # fmt: skip


def _names(convention: dict, part: str, side: str) -> str:
    name = convention["names"][part.rstrip("+")]
    return name.format(S=convention["sides"][side]) if "{S}" in name else name


def build_bvh(convention: dict, frames: int = 60, fps: float = 30.0) -> str:
    """A BVH text: the template skeleton named, nested and scaled as ``convention`` says, walking in place."""
    scale, spine = convention.get("scale", 1.0), convention["spine"]
    parts: list[tuple[str, str | None, np.ndarray]] = []  # (name, parent name, offset)
    root = convention.get("root")  # e.g. Unreal's 'root' on the floor above the pelvis
    if root:
        parts.append((root, None, np.zeros(3)))
    hips = convention["names"]["hips"]
    parts.append((hips, root, np.array([0.0, 95, 0]) if root else np.zeros(3)))  # a root's channels replace it
    parent = hips
    for k, s in enumerate(spine):
        parts.append((s, parent, np.array([0, 48 / len(spine), 0]) if k else np.array([0, 6, 0])))
        parent = s
    top = parent
    for side in ("L", "R"):
        sign = 1 if side == "L" else -1
        for part in ("hip+", "knee+", "ankle+", "toe+", "collar+", "shoulder+", "elbow+", "wrist+"):
            key = part.rstrip("+")
            if convention["names"].get(key) is None:
                continue
            par_part = _TEMPLATE[part][0]
            par = {"hips": hips, "spine_top": top}.get(par_part) or _names(convention, par_part, side)
            if key == "hip" and convention.get("hip_joint"):  # CMU's LHipJoint-style extra joint
                extra = convention["hip_joint"].format(S=convention["sides"][side])
                parts.append((extra, hips, np.zeros(3)))
                par = extra
            off = np.array(_TEMPLATE[part][1], float) * [sign, 1, 1]
            parts.append((_names(convention, part, side), par, off))
            for helper in convention.get("helpers", {}).get(key, []):  # twist bones: leaf children
                parts.append((helper.format(S=convention["sides"][side]), _names(convention, part, side), off * 0.5))
    parts.append((convention["names"]["neck"], top, np.array(_TEMPLATE["neck"][1], float)))
    parts.append((convention["names"]["head"], convention["names"]["neck"], np.array(_TEMPLATE["head"][1], float)))
    for extra, par in convention.get("extras", []):
        parts.append((extra, par, np.array([1.0, 1.0, 1.0])))
    up_z = convention.get("up") == "z"
    children: dict[str | None, list[int]] = {}
    for k, (_, par, _) in enumerate(parts):
        children.setdefault(par, []).append(k)
    lines, order = ["HIERARCHY"], []

    def fmt(v: np.ndarray) -> str:
        v = v * scale
        v = np.array([v[0], -v[2], v[1]]) if up_z else v
        return " ".join(f"{x:.4f}" for x in v)

    def emit(k: int, depth: int) -> None:
        name, par, off = parts[k]
        pad = "\t" * depth
        order.append(name)
        lines.append(f"{pad}{'ROOT' if par is None else 'JOINT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}\tOFFSET {fmt(off)}")
        chans = "6 Xposition Yposition Zposition" if par is None else "3"
        lines.append(f"{pad}\tCHANNELS {chans} Zrotation Xrotation Yrotation")
        for c in children.get(name, []):
            emit(c, depth + 1)
        if name not in children:
            end_site = f"{pad}\t\tOFFSET {fmt(np.array([0, 0, 4.0]))}"
            lines.extend([f"{pad}\tEnd Site", pad + "\t{", end_site, pad + "\t}"])
        lines.append(pad + "}")

    emit(0, 0)
    t = np.arange(frames) / fps
    rows = []
    for k in range(frames):
        values = []
        for name in order:
            if name == order[0]:
                start = np.array([0, 95 if not root else 0, 0]) * scale
                start = np.array([start[0], -start[2], start[1]]) if up_z else start
                values += [*start, 0, 0, 0]
            else:
                words = name_words(name)
                swing = 20 * np.sin(2 * np.pi * t[k]) * (1 if side_of(words) == "L" else -1)
                leg = any(w in ("thigh", "hip", "upleg", "leg", "upperleg") for w in words)
                values += [0.0, swing if leg else 0.0, 0]
        rows.append(" ".join(f"{v:.4f}" for v in values))
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {1 / fps:.7f}", *rows]
    return "\n".join(lines) + "\n"


LR = {"L": "Left", "R": "Right"}
CONVENTIONS = {
    "xsens_mvn": {  # MVN Analyze: Chest..Chest4, RightCollar/RightShoulder/RightElbow/RightWrist, cm
        "sides": LR, "spine": ["Chest", "Chest2", "Chest3", "Chest4"],
        "names": {"hips": "Hips", "neck": "Neck", "head": "Head", "collar": "{S}Collar", "shoulder": "{S}Shoulder",
                  "elbow": "{S}Elbow", "wrist": "{S}Wrist", "hip": "{S}Hip", "knee": "{S}Knee", "ankle": "{S}Ankle",
                  "toe": "{S}Toe"},
    },
    "second_life": {  # SL/OpenSim avatar: hip, abdomen, chest, lCollar, lShldr, ...; inches; no toes
        "sides": {"L": "l", "R": "r"}, "spine": ["abdomen", "chest"], "scale": 1 / 2.54,
        "names": {"hips": "hip", "neck": "neck", "head": "head", "collar": "{S}Collar", "shoulder": "{S}Shldr",
                  "elbow": "{S}ForeArm", "wrist": "{S}Hand", "hip": "{S}Thigh", "knee": "{S}Shin", "ankle": "{S}Foot",
                  "toe": None},
        "extras": [("figureHair", "head")],
    },
    "unreal_mannequin": {  # UE4 mannequin: root on the floor, pelvis, spine_01..03, clavicle_l, twist bones, ik bones
        "sides": {"L": "l", "R": "r"}, "spine": ["spine_01", "spine_02", "spine_03"], "root": "root",
        "names": {"hips": "pelvis", "neck": "neck_01", "head": "head", "collar": "clavicle_{S}",
                  "shoulder": "upperarm_{S}", "elbow": "lowerarm_{S}", "wrist": "hand_{S}", "hip": "thigh_{S}",
                  "knee": "calf_{S}", "ankle": "foot_{S}", "toe": "ball_{S}"},
        "helpers": {"shoulder": ["upperarm_twist_01_{S}"], "hip": ["thigh_twist_01_{S}"]},
        "extras": [("ik_foot_root", "root"), ("ik_foot_l", "ik_foot_root"), ("ik_hand_root", "root")],
    },
    "mocapnet_body25": {  # MocapNET / BODY25-style lower-case names: hip, abdomen, chest, rshoulder, relbow, rhand
        "sides": {"L": "l", "R": "r"}, "spine": ["abdomen", "chest"],
        "names": {"hips": "hip", "neck": "neck", "head": "head", "collar": "{S}collar", "shoulder": "{S}shoulder",
                  "elbow": "{S}elbow", "wrist": "{S}hand", "hip": "{S}hip", "knee": "{S}knee", "ankle": "{S}foot",
                  "toe": "toe1-1.{S}"},
        "extras": [("lefteye", "head"), ("righteye", "head")],
    },
    "mixamo_any_prefix": {  # Mixamo with a numbered namespace, metres
        "sides": LR, "spine": ["mixamorig12:Spine", "mixamorig12:Spine1", "mixamorig12:Spine2"], "scale": 0.01,
        "names": {"hips": "mixamorig12:Hips", "neck": "mixamorig12:Neck", "head": "mixamorig12:Head",
                  "collar": "mixamorig12:{S}Shoulder", "shoulder": "mixamorig12:{S}Arm",
                  "elbow": "mixamorig12:{S}ForeArm", "wrist": "mixamorig12:{S}Hand", "hip": "mixamorig12:{S}UpLeg",
                  "knee": "mixamorig12:{S}Leg", "ankle": "mixamorig12:{S}Foot", "toe": "mixamorig12:{S}ToeBase"},
    },
    "3dsmax_biped_z_up": {  # 3ds Max Biped, Z up: Bip01 Pelvis, Bip01 L Thigh, Bip01 L Calf, ...
        "sides": {"L": "L", "R": "R"}, "spine": ["Bip01 Spine", "Bip01 Spine1", "Bip01 Spine2"], "up": "z",
        "names": {"hips": "Bip01 Pelvis", "neck": "Bip01 Neck", "head": "Bip01 Head", "collar": "Bip01 {S} Clavicle",
                  "shoulder": "Bip01 {S} UpperArm", "elbow": "Bip01 {S} Forearm", "wrist": "Bip01 {S} Hand",
                  "hip": "Bip01 {S} Thigh", "knee": "Bip01 {S} Calf", "ankle": "Bip01 {S} Foot",
                  "toe": "Bip01 {S} Toe0"},
    },
    "lafan1_100style": {  # LaFAN1 / 100STYLE-like: Hips, Spine..Spine2, LeftUpLeg, LeftToe; cm
        "sides": LR, "spine": ["Spine", "Spine1", "Spine2"],
        "names": {"hips": "Hips", "neck": "Neck", "head": "Head", "collar": "{S}Shoulder", "shoulder": "{S}Arm",
                  "elbow": "{S}ForeArm", "wrist": "{S}Hand", "hip": "{S}UpLeg", "knee": "{S}Leg", "ankle": "{S}Foot",
                  "toe": "{S}Toe"},
    },
    "optitrack_motive": {  # Motive skeleton export: LThigh, LShin, LFoot, LToe, LShoulder, LUArm, LFArm, LHand
        "sides": {"L": "L", "R": "R"}, "spine": ["Ab", "Chest"],
        "names": {"hips": "Hips", "neck": "Neck", "head": "Head", "collar": "{S}Shoulder", "shoulder": "{S}UArm",
                  "elbow": "{S}FArm", "wrist": "{S}Hand", "hip": "{S}Thigh", "knee": "{S}Shin", "ankle": "{S}Foot",
                  "toe": "{S}Toe"},
    },
}


@pytest.mark.parametrize("convention", sorted(CONVENTIONS))
def test_exporter_conventions_import_without_options(tmp_path: Path, convention: str) -> None:
    spec = CONVENTIONS[convention]
    path = tmp_path / f"{convention}.bvh"
    path.write_text(build_bvh(spec))
    result = import_file(path)
    _check_body(result.joints, 60, 30.0, floor_tolerance_m=0.15)
    notes = " ".join(result.notes)
    assert f"up axis {'z' if spec.get('up') == 'z' else 'y'} (inferred" in notes
    # the limbs went to the joints the exporter means
    from mdd_core.mocap.rigs import PRESETS

    preset = PRESETS.get(result.rig)
    for smpl, part in (("L_knee", "knee"), ("R_elbow", "elbow"), ("L_shoulder", "shoulder"), ("R_wrist", "wrist")):
        side = smpl[0]
        expected = _names(spec, part, side)
        if preset is not None:
            assert preset.joints[smpl].a == preset.canonical(expected), (smpl, preset.joints[smpl])
        else:
            assert f"{smpl} <- {expected}" in notes, notes
