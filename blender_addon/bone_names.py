"""Which bone of a user's armature is which SMPL joint, without ``bpy``.

Where a bone map comes from (:func:`guess_mapping` tries 1, then 2; 3 and 4 are read from files):

1. **Presets** of the rig families people bring: Mixamo (any ``mixamorig*:`` prefix), Rigify metarig
   names, the Unreal mannequin (also MPFB's and Quaternius' game-engine rigs), Character Creator /
   iClone (``CC_Base_``), DAZ Genesis 2 and 3/8, VRoid (``J_Bip_``), the VRM humanoid names,
   MakeHuman / MPFB's default skeleton and Auto-Rig Pro's deform bones. Any prefix before a
   preset's own names is accepted (``Armature_Hips``, ``RL_CC_Base_Hip``).
2. **Names and hierarchy** (``HIERARCHY``) for everything else: ``mdd_core.mocap.humanoid``, the
   matcher the mocap importer uses on foreign BVH files, reads the bone names fuzzily (left/right
   written any way, twist and helper bones skipped) and lets the tree decide (the pelvis is where the
   legs meet, the chest where the arms meet). Spine joints and collars it would place between two
   bones, and toes a rig lacks, are left to ``sparse_rig`` (the rig's own spine chain, else virtual joints).
3. **A mapping file** a user saved from the panel (or wrote): JSON ``{"pelvis": "Hips", ...}`` or lines
   ``SMPL_joint bone``, the same format ``mdd import --mapping`` reads (:func:`read_mapping_file`).
4. **A VRM file's own humanoid table** (:func:`vrm_mapping`), which names its bones whatever they are called.

Whatever is found fills the panel's bone map, where the user can correct it; ``retarget_math.check_mapping``
and ``sparse_rig`` then judge it against the rig's hierarchy.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from mdd_core.errors import MotionFormatError
from mdd_core.io import atomic_write_text
from mdd_core.mocap.humanoid import match_humanoid
from mdd_core.mocap.mapping import BONE_MAP_FORMAT, read_mapping
from mdd_core.mocap.rigs import UnknownRigError

from . import posemath as pm

__all__ = ["PRESETS", "PRESET_ITEMS", "match_preset", "match_hierarchy", "guess_mapping", "read_mapping_file",
           "write_mapping_file", "vrm_mapping", "MAPPING_FORMAT"]  # fmt: skip

MAPPING_FORMAT = BONE_MAP_FORMAT


_CENTRE = ("pelvis", "spine1", "spine2", "spine3", "neck", "head")
_LEFT = ("L_hip", "L_knee", "L_ankle", "L_foot", "L_collar", "L_shoulder", "L_elbow", "L_wrist")


def _table(centre: tuple[str, ...], left: tuple[str, ...], swap: tuple[str, str]) -> dict[str, str]:
    """SMPL joint -> bone from the centre bones (``_CENTRE``'s order) and the left side's (``_LEFT``'s); the
    right side's bone names have ``swap[1]`` where the left's have ``swap[0]`` (its first occurrence)."""
    table = dict(zip(_CENTRE, centre, strict=True)) | dict(zip(_LEFT, left, strict=True))
    table |= {j.replace("L_", "R_", 1): b.replace(swap[0], swap[1], 1) for j, b in zip(_LEFT, left, strict=True)}
    return {j: table[j] for j in pm.JOINT_NAMES}


def _unreal(s: str) -> dict[str, str]:
    limbs = ("thigh", "calf", "foot", "ball", "clavicle", "upperarm", "lowerarm", "hand")
    return _table(("pelvis", "spine_01", "spine_02", "spine_03", "neck_01", "head"), tuple(b + s for b in limbs),
                  (s, s.replace("l", "r").replace("L", "R")))  # fmt: skip


# Each preset: one or more tables (variants of one family), the first is the one shown in the panel.
_TABLES: dict[str, list[dict[str, str]]] = {
    "MIXAMO": [_table(("Hips", "Spine", "Spine1", "Spine2", "Neck", "Head"),
                      ("LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "LeftShoulder", "LeftArm", "LeftForeArm",
                       "LeftHand"), ("Left", "Right"))],
    "RIGIFY": [_table(("spine", "spine.001", "spine.002", "spine.003", "spine.004", "spine.006"),
                      ("thigh.L", "shin.L", "foot.L", "toe.L", "shoulder.L", "upper_arm.L", "forearm.L", "hand.L"),
                      (".L", ".R"))],
    # Unreal Engine 4/5 mannequin; sides also written ".l", "_L", ".L" (GDQuest's Mannequiny: thigh.l)
    "UNREAL": [_unreal(s) for s in ("_l", ".l", "_L", ".L")],
    # Character Creator 3/4 and iClone: the legs hang from CC_Base_Pelvis under CC_Base_Hip (left unposed)
    "CHARACTER_CREATOR": [_table(
        ("CC_Base_Hip", "CC_Base_Waist", "CC_Base_Spine01", "CC_Base_Spine02", "CC_Base_NeckTwist01", "CC_Base_Head"),
        ("CC_Base_L_Thigh", "CC_Base_L_Calf", "CC_Base_L_Foot", "CC_Base_L_ToeBase", "CC_Base_L_Clavicle",
         "CC_Base_L_Upperarm", "CC_Base_L_Forearm", "CC_Base_L_Hand"), ("_L_", "_R_"))],
    # DAZ Genesis 3 and 8 (bend bones keyed, twist bones left at rest), then Genesis 2 (also cgspeed's DAZ BVH)
    "DAZ": [_table(("hip", "abdomenLower", "chestLower", "chestUpper", "neckLower", "head"),
                   ("lThighBend", "lShin", "lFoot", "lToe", "lCollar", "lShldrBend", "lForearmBend", "lHand"),
                   ("l", "r")),
            _table(("hip", "abdomen", "abdomen2", "chest", "neck", "head"),
                   ("lThigh", "lShin", "lFoot", "lToe", "lCollar", "lShldr", "lForeArm", "lHand"), ("l", "r"))],
    "VROID": [_table(("J_Bip_C_Hips", "J_Bip_C_Spine", "J_Bip_C_Chest", "J_Bip_C_UpperChest", "J_Bip_C_Neck",
                      "J_Bip_C_Head"),
                     ("J_Bip_L_UpperLeg", "J_Bip_L_LowerLeg", "J_Bip_L_Foot", "J_Bip_L_ToeBase", "J_Bip_L_Shoulder",
                      "J_Bip_L_UpperArm", "J_Bip_L_LowerArm", "J_Bip_L_Hand"), ("_L_", "_R_"))],
    # The VRM humanoid's own bone names (upperChest is optional in VRM: sparse_rig makes it virtual)
    "VRM": [_table(("hips", "spine", "chest", "upperChest", "neck", "head"),
                   ("leftUpperLeg", "leftLowerLeg", "leftFoot", "leftToes", "leftShoulder", "leftUpperArm",
                    "leftLowerArm", "leftHand"), ("left", "right"))],
    # MakeHuman 1.x / MPFB "default" skeleton: five spine bones, two per limb segment (the first keyed)
    "MAKEHUMAN": [_table(("root", "spine04", "spine02", "spine01", "neck01", "head"),
                         ("upperleg01.L", "lowerleg01.L", "foot.L", "toe3-1.L", "clavicle.L", "upperarm01.L",
                          "lowerarm01.L", "wrist.L"), (".L", ".R"))],
    # Auto-Rig Pro's deform bones as its game-engine export writes them
    "AUTO_RIG_PRO": [_table(("root.x", "spine_01.x", "spine_02.x", "spine_03.x", "neck.x", "head.x"),
                            ("thigh_stretch.l", "leg_stretch.l", "foot.l", "toes_01.l", "shoulder.l", "arm_stretch.l",
                             "forearm_stretch.l", "hand.l"), (".l", ".r"))],
}  # fmt: skip
PRESETS: dict[str, dict[str, str]] = {key: tables[0] for key, tables in _TABLES.items()}

# (identifier, label, description) for the panel's menu; HIERARCHY and RIGIFY_RIG are not name tables
PRESET_ITEMS = (
    ("AUTO", "Auto", "The preset matching most bones, else the names and hierarchy"),
    ("MIXAMO", "Mixamo", "mixamorig:Hips, LeftUpLeg, ... (any prefix)"),
    ("RIGIFY", "Rigify metarig", "Rigify metarig names: spine, thigh.L, ..."),
    ("RIGIFY_RIG", "Rigify rig", "A generated Rigify rig: keys on its FK controls, switches set to FK"),
    ("UNREAL", "Unreal", "Unreal mannequin names: pelvis, spine_01, thigh_l (or thigh.l), ..."),
    ("CHARACTER_CREATOR", "Character Creator", "CC3/CC4 and iClone: CC_Base_Hip, CC_Base_L_Thigh, ..."),
    ("DAZ", "DAZ Genesis", "Genesis 3/8 (hip, lThighBend, lShldrBend, ...) or Genesis 2 (lThigh, lShldr, ...)"),
    ("VROID", "VRoid", "VRoid Studio: J_Bip_C_Hips, J_Bip_L_UpperLeg, ..."),
    ("VRM", "VRM humanoid", "VRM humanoid bone names: hips, leftUpperLeg, ..."),
    ("MAKEHUMAN", "MakeHuman / MPFB", "MakeHuman and MPFB default skeleton: root, spine05..01, upperleg01.L, ..."),
    ("AUTO_RIG_PRO", "Auto-Rig Pro", "Auto-Rig Pro deform bones: root.x, thigh_stretch.l, arm_stretch.l, ..."),
    ("HIERARCHY", "Any names", "Read the bone names and the hierarchy: the legs meet at the pelvis, the arms at the "
                               "chest; twist and helper bones skipped"),
)  # fmt: skip


def match_preset(bone_names: Iterable[str], preset: str = "AUTO") -> tuple[str, dict[str, str]]:
    """(preset name, SMPL joint -> bone) for an armature's bones, by the name tables alone.

    ``preset='AUTO'`` tries every table and keeps the one matching most bones. Any prefix before a
    table's pelvis name counts for all its bones. Joints without a match are left out.
    """
    names = set(bone_names)
    tried = _TABLES if preset == "AUTO" else {preset: _TABLES[preset]} if preset in _TABLES else None
    if tried is None:
        raise ValueError(f"preset: {preset!r} is not one of AUTO, {', '.join(_TABLES)}")
    best: tuple[str, dict[str, str]] = ("NONE", {})
    for key, tables in tried.items():
        for table in tables:
            pelvis = table["pelvis"]
            prefixes = {""} | {n[: -len(pelvis)] for n in names if n.endswith(pelvis)}
            for prefix in sorted(prefixes):
                found = {j: prefix + b for j, b in table.items() if prefix + b in names}
                if key == "RIGIFY" and "head" not in found:
                    found.update(_rigify_short_neck(names, prefix))
                if len(found) > len(best[1]):
                    best = (key, found)
    return best


def _rigify_short_neck(names: set[str], prefix: str = "") -> dict[str, str]:
    """A metarig with a one-bone neck ends its spine at spine.005 (no spine.006): that last bone is the head.

    So it is in an orange-juice-games male base mesh (CC0, tests/data/characters): spine.004 neck, spine.005 head.
    """
    chain = [f"{prefix}spine.{i:03d}" for i in range(1, 10)]
    last = max((i for i, b in enumerate(chain) if b in names), default=-1)
    return {"head": chain[last]} if last == 4 and f"{prefix}spine.004" in names else {}


def match_hierarchy(names: Sequence[str], parents: Sequence[int], heads: np.ndarray) -> dict[str, str]:
    """SMPL joint -> bone read from the bone names and the tree (``mdd_core.mocap.humanoid``).

    ``names``/``parents`` (index, -1 for roots) in one order, ``heads`` (B, 3) the bones' rest heads.
    A joint the matcher would place between two bones (a spine joint, a collar) is left out, and so are the toes
    of a rig with nothing below its ankles: ``sparse_rig`` picks the spine from the rig's spine chain and makes
    the rest virtual. ValueError (naming what is missing) when the
    rig has no legs, arms or head the matcher can find.
    """
    order = _parents_first(parents)  # the matcher reads a file's joint order, where parents come first
    where = {k: n for n, k in enumerate(order)}
    heads = np.asarray(heads, dtype=float).reshape(-1, 3)[order]
    try:
        match = match_humanoid([names[k] for k in order], [where[parents[k]] if parents[k] >= 0 else -1
                                                           for k in order], heads, toes=False)  # fmt: skip
    except UnknownRigError as exc:
        raise ValueError(f"bone names: {exc}") from None
    out = {j: p.a for j, p in match.preset.joints.items() if p.b is None}
    for side in "LR":  # an ankle with nothing below it stands for its own toe: the toe is left to sparse_rig
        if out.get(f"{side}_foot") == out.get(f"{side}_ankle"):
            del out[f"{side}_foot"]
    return out


def _parents_first(parents: Sequence[int]) -> list[int]:
    """The bone indices in an order where each bone's parent comes before it (roots in their own order)."""
    children: dict[int, list[int]] = {}
    for k, p in enumerate(parents):
        children.setdefault(int(p), []).append(k)
    order: list[int] = []
    stack = list(reversed(children.get(-1, [])))
    while stack:
        k = stack.pop()
        order.append(k)
        stack += reversed(children.get(k, []))
    if len(order) != len(parents):
        raise ValueError("bone names: the parents do not form a tree")
    return order


def guess_mapping(names: Sequence[str], parents: Sequence[int], heads: np.ndarray,
                  preset: str = "AUTO") -> tuple[str, dict[str, str]]:  # fmt: skip
    """(preset, SMPL joint -> bone): ``match_preset``; with ``AUTO``, when no table maps all 22 joints, also the
    names-and-hierarchy matcher alone and the best table completed by it (a metarig with one renamed bone), keeping
    whichever maps the most joints that no rig may lack, then the most joints. Joints without a match are left
    out."""
    if preset == "HIERARCHY":
        try:
            return preset, match_hierarchy(names, parents, heads)
        except ValueError:
            return preset, {}
    found = match_preset(names, preset)
    if preset != "AUTO" or len(found[1]) == pm.NUM_JOINTS:
        return found
    try:
        by_tree = match_hierarchy(names, parents, heads)
    except ValueError:
        return found
    used = set(found[1].values())
    completed = {**found[1], **{j: b for j, b in by_tree.items() if j not in found[1] and b not in used}}
    label = f"{found[0]}+HIERARCHY" if found[1] else "HIERARCHY"  # the table's names, the rest by the tree
    candidates = [found, ("HIERARCHY", by_tree), (label, completed)]  # ties: the earlier
    return max(candidates, key=lambda c: (sum(j in c[1] for j in _REQUIRED), len(c[1])))


# The joints every rig needs a bone for (sparse_rig makes the spine joints, collars and toes virtual when missing)
_REQUIRED = tuple(j for j in pm.JOINT_NAMES if not j.startswith("spine") and not j.endswith(("_collar", "_foot")))


def read_mapping_file(path: str | Path) -> dict[str, str]:
    """SMPL joint -> bone from a mapping file (the panel's saved JSON, JSON ``{joint: bone}`` or lines
    ``joint bone``: ``mdd_core.mocap.mapping.read_mapping``); ValueError naming the file and the problem."""
    try:
        points = read_mapping(path)
    except MotionFormatError as exc:
        raise ValueError(str(exc)) from None
    between = [j for j, p in points.items() if p.b is not None]
    if between:
        raise ValueError(f"{path}: {', '.join(between)}: expected one bone name, not a point between two bones")
    return {j: p.a for j, p in points.items()}


def write_mapping_file(path: str | Path, mapping: Mapping[str, str], *, armature: str = "",
                       preset: str = "") -> None:  # fmt: skip
    """Write ``mapping`` as JSON (written to a temporary file, then renamed): ``{"format", "armature", "preset",
    "mapping": {joint: bone}}`` in SMPL order; ``read_mapping_file`` and ``mdd import --mapping`` read it back."""
    rows = {j: mapping[j] for j in pm.JOINT_NAMES if mapping.get(j)}
    doc = {"format": MAPPING_FORMAT, "version": 1, "armature": armature, "preset": preset, "mapping": rows}
    atomic_write_text(path, json.dumps(doc, indent=2) + "\n")


# VRM humanoid bone -> SMPL joint (VRM 0.x and 1.0 name them alike; upperChest and the toes are optional there)
_VRM_TO_SMPL = dict(zip(PRESETS["VRM"].values(), PRESETS["VRM"].keys(), strict=True))


def vrm_mapping(path: str | Path) -> dict[str, str]:
    """SMPL joint -> node name from a VRM file's own humanoid table (VRM 0.x ``extensions.VRM`` or 1.0
    ``extensions.VRMC_vrm``); Blender's glTF importer names each bone after its node. ValueError naming the file
    when it is not a binary glTF with a VRM humanoid."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            header = f.read(20)
            if len(header) < 20 or header[:4] != b"glTF" or header[16:20] != b"JSON":
                raise ValueError(f"{path}: not a binary glTF/VRM file")
            doc = json.loads(f.read(int.from_bytes(header[12:16], "little")).decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read its glTF JSON ({exc.__class__.__name__})") from None
    nodes = doc.get("nodes") or []
    ext = doc.get("extensions") or {}
    if "VRMC_vrm" in ext:
        table = {k: v.get("node") for k, v in (ext["VRMC_vrm"].get("humanoid", {}).get("humanBones") or {}).items()}
    elif "VRM" in ext:
        table = {b.get("bone"): b.get("node") for b in ext["VRM"].get("humanoid", {}).get("humanBones") or []}
    else:
        raise ValueError(f"{path}: no VRM humanoid (extensions VRM or VRMC_vrm) in the file")
    out = {}
    for bone, node in table.items():
        if bone in _VRM_TO_SMPL and isinstance(node, int) and 0 <= node < len(nodes):
            out[_VRM_TO_SMPL[bone]] = str(nodes[node].get("name") or f"node{node}")
    return out
