"""Characters made by other people, as Blender's own importers leave them (tests/data/characters/LICENSE.md).

The character files are not in the repository (see LICENSE.md there for why and where each
comes from); ``folder()`` looks for them in ``$MDD_CHARACTERS`` (a folder), else in
``tests/data/characters``. Tests skip when a file is missing.

Each entry: the file, its SHA-256, the preset ``guess_mapping`` is expected to find, what is known
of the rig and the SMPL joints it has no bone for (those go through ``sparse_rig``; ``measure_sparse``
measures them).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DEFAULT_FOLDER = HERE.parent / "data" / "characters"


@dataclass(frozen=True)
class Character:
    key: str
    file: str
    sha256: str
    preset: str  # what the mapping is found by (retarget.guess_mapping's preset, or "VRM table")
    note: str
    missing: tuple[str, ...] = ()  # SMPL joints the rig has no bone for (virtual joints, sparse_rig)
    picture: bool = False  # its licence lets the README show a render of it
    refused: str = ""  # the one-line refusal expected (a rig that cannot be keyed), as a regular expression


CHARACTERS: tuple[Character, ...] = (
    Character(
        "male_base_mesh", "male_base_mesh.glb",
        "206cb651484baf9aaa29a030a38feecbe29575c3e1cbd820a58fa343c2ae14c4",
        "RIGIFY",
        "orange-juice-games' CC0 base mesh: a Rigify metarig with a one-bone neck (no spine.006), "
        "A-pose, facing +X, armature origin at the pelvis", picture=True,
    ),
    Character(
        "mannequiny", "mannequiny-0.3.0.glb",
        "8005cc2ab9221ad605be2d1cbb89eea894583e72bd5f50a5fbe40243a64f0493",
        "UNREAL",
        "GDQuest's Mannequiny 0.3.0 (CC BY 4.0): Unreal-style names with '.l' sides, two spine bones "
        "(spine_01, spine_02: no third), so 21 of 22 joints map; spine2 is virtual (sparse_rig)",
        missing=("spine3",), picture=True,
    ),
    Character(
        "xbot", "Xbot_threejs.glb", "002f8d269de68e5dce3d25195caf390d1aa359bbfaae3fcf4c8dc78ec36c3ba5", "MIXAMO",
        "Mixamo's X Bot as three.js ships it (glTF): mixamorig: names, T-pose, eye and HeadTop_End leaves",
        picture=True,
    ),
    Character(
        "mixamo_fbx", "mixamo_threejs.fbx", "062bfc75d03a68b8a4aaa4cae6d50c6624bef45684df8aca5302ab1023e27d6c",
        "MIXAMO",
        "a Mixamo FBX download (three.js' examples/models/fbx/mixamo.fbx): at the FBX importer's defaults the "
        "armature object is rotated 90 degrees about X and scaled 0.01", picture=True,
    ),
    Character(
        "soldier", "Soldier_threejs.glb", "dfb230fc1f942f259dd00281a1186953ad602fc5d69067ce63e24b2aa439736b",
        "MIXAMO", "three.js' Soldier (Mixamo rig, an old glTF exporter, two skins): faces +Y, away from the front",
    ),
    Character(
        "readyplayer_me", "readyplayer.me_threejs.glb",
        "b69cec7a5cc7dc7e1c1f19c324024d090ae06e1315441a7bce4bf236112addc1", "MIXAMO",
        "a Ready Player Me avatar (three.js' examples): Mixamo names without a prefix, arms 59 degrees down",
    ),
    Character(
        "vroid_boy", "anime_boy_vroid_gltf/anime_boy_vroid.gltf",
        "1c0d4d68957f1051a0edbb9e1e297699e80c18cb736884bd5f8aed90b9049c65", "HIERARCHY",
        "a VRoid character converted by Sketchfab (glTF + .bin + textures): J_Bip_ names with numbers appended "
        "(J_Bip_L_UpperArm_78), so no preset matches; the names and hierarchy do. Faces +Y", picture=True,
    ),
    Character(
        "cryptovoxels", "cryptovoxels.vrm", "c5b3ae99adb04138f757b26e836c9e7d763377e7dd7b0c646c2515e818e0cad3",
        "VRM table",
        "a VRM 0.x avatar (names with spaces: 'Left leg', 'Left elbow'); the file's own humanoid table maps it. "
        "Faces +Y (VRM 0.x)", picture=True,
    ),
    Character(
        "vrm1", "VRMConstraintTest_godot_ik_humanoid.glb",
        "e726841cd8c1aceef34ffd66ec44464bb82bfc225ef5ea1141a4d9de8dce7f09", "VRM table",
        "a VRM 1.0 avatar (VRMC_vrm; Blender-style names upper_leg.L, upper_chest) saved as .glb. A test of VRM's "
        "node constraints: its arm pieces are weighted to aim/rotation helper bones beside the arm chain that those "
        "constraints drive, which Blender's importer does not make, so they stay at rest (no picture)",
    ),
    Character(
        "go_makehuman", "GoMakeHumanDot_anim.glb",
        "bfa842a5c59cd48669ab957a51ad32fde4e02a975d16e75ca262fba4d9702d75", "HIERARCHY",
        "a MakeHuman body rigged with Rigify-like names (hips, chest1, thigh.L; CC0), seven skins on one "
        "armature, A-pose", picture=True,
    ),
    Character(
        "cesium_man", "CesiumMan.glb", "d9331e2448b9926a95fdf80f7ee1eff0be8b2c8eb12d503bfbe96aa3a9a59411",
        "HIERARCHY",
        "Khronos' CesiumMan (19 joints named Skeleton_torso_joint_1, leg_joint_L_3, ...): no name says foot, hand "
        "or head, so the matcher takes the ends of its leg, arm and neck chains; no collars (virtual)",
        missing=("spine2", "L_collar", "R_collar"), picture=True,
    ),
    Character(
        "lowpoly_kobold", "LowPolyBoldV2_OverteItems.fbx",
        "5a544142b400751c7c79001488c95fbab9e2760b5fddcee5b9c30811b9740049", "RIGIFY+HIERARCHY",
        "an Overte avatar (FBX): Rigify metarig names with its thighs renamed 'Upper-Leg.L'; the table maps 20 "
        "joints, the hierarchy the thighs",
    ),
    Character(
        "meebit", "meebit_09842.vrm", "a1352daa10a33d21cc73de1464ab8bcf31047302e8d33504e04dc0fc9a65efa4",
        "VRM table",
        "a voxel Meebit (VRM 0.x, 19 bones: HipsBone, LeftUpperLegBone, ...) with no toe bones: virtual toes at the "
        "ball of each foot; its licence forbids redistribution, so no picture", missing=("L_foot", "R_foot"),
    ),
    Character(
        "robot_expressive", "RobotExpressive_threejs.glb",
        "047f5e5fb3bb6d378bd1df16ca6137f2a596c99b3a1b5690b4020c05aaf6f319", "MIXAMO",
        "Quaternius' RobotExpressive (CC0): an IK rig whose feet hang from the root, not from the legs, and whose "
        "hands are palms: refused in one line",
        refused=r"unmapped required bones: L_hip, R_hip, L_knee, R_knee, L_ankle, R_ankle, L_shoulder, R_shoulder",
    ),
)  # fmt: skip


def folder() -> Path:
    """Where the character files are: ``$MDD_CHARACTERS`` if set, else ``tests/data/characters``."""
    env = os.environ.get("MDD_CHARACTERS")
    return Path(env) if env else DEFAULT_FOLDER


def path_of(c: Character) -> Path | None:
    """The file of ``c``, or None when it is not there."""
    p = folder() / c.file
    return p if p.is_file() else None


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def import_character(path: Path):
    """Import ``path`` with Blender's importer at its defaults into the current scene; the one armature added."""
    import bpy

    before = {o.name for o in bpy.data.objects}
    suffix = Path(path).suffix.lower()
    if suffix in (".glb", ".gltf", ".vrm"):
        bpy.ops.import_scene.gltf(filepath=str(path))
    elif suffix == ".fbx":
        bpy.ops.import_scene.fbx(filepath=str(path))
    else:
        raise ValueError(f"{path}: no importer for {suffix}")
    added = [o for o in bpy.data.objects if o.name not in before]
    arms = [o for o in added if o.type == "ARMATURE"]
    assert len(arms) == 1, [o.name for o in added]
    bpy.context.view_layer.update()
    return arms[0]



def character_mapping(c: Character, obj, path: Path) -> dict[str, str]:
    """The bone map batch ``--target`` uses for ``c``'s file (``batch.target_mapping``: the guess, or a VRM's own
    humanoid table over it)."""
    from blender_addon import batch, retarget

    found = batch.target_mapping(obj, path)
    return found if found is not None else retarget.guess_mapping(obj)[1]


def measure_sparse(obj, full: dict[str, str], virtual: tuple[str, ...], joints_y, scale: float) -> dict:
    """``imported_rigs.measure`` for a rig keyed by ``retarget.retarget_motion`` (some joints virtual).

    Segment angles are split: ``dir_*`` over the driven segments between real joints (as ``measure``);
    ``skipped_*`` over the segments that jump a virtual joint (spine1 -> spine3 past a virtual spine2): the rig
    cannot bend there, so this is the bend it loses. A shoulder under a virtual collar hangs where the rig's
    chest puts it (as SMPL's collar does in ``measure``), so it is in neither.
    """
    import imported_rigs as ir

    from blender_addon import placement, sparse_rig
    from blender_addon import posemath as pm

    real = [j for j, n in enumerate(pm.JOINT_NAMES) if n not in virtual]
    col = {j: k for k, j in enumerate(real)}
    rest = sparse_rig.sparse_rest_pose(obj, full, virtual)
    mw = np.array(obj.matrix_world)
    frames = np.arange(1, len(joints_y) + 1)
    got = ir.evaluated_heads(obj, [full[pm.JOINT_NAMES[j]] for j in real], frames)
    want = placement.world_motion(joints_y, mw, rest.heads, scale=scale)[:, real]
    rp = sparse_rig._real_parents(virtual)
    driven, skipped = [], []
    for j in real:
        p = int(rp[j])
        if p < 0:
            continue
        if p == pm.PARENTS[j]:
            if (p, j) in ir.SEGMENTS:
                driven.append((col[p], col[j]))
        elif j not in (pm.L_SHOULDER, pm.R_SHOULDER):
            skipped.append((col[p], col[j]))

    def angles(pairs):
        if not pairs:
            return np.zeros((len(frames), 1))
        return np.stack([ir._angle_deg(got[:, j] - got[:, p], want[:, j] - want[:, p]) for p, j in pairs], -1)

    d, s = angles(driven), angles(skipped)
    first = col[min(j for j in (pm.SPINE1, pm.SPINE2, pm.SPINE3) if j in col)]
    up = ir._angle_deg(got[:, first] - got[:, 0], want[:, first] - want[:, 0])
    feet = [col[j] for j in (pm.L_ANKLE, pm.R_ANKLE, pm.L_FOOT, pm.R_FOOT) if j in col]
    rest_w = placement.to_world(mw, rest.heads[real])
    lowest, rest_lowest = got[:, feet, 2].min(), rest_w[feet, 2].min()
    toes = [j for j in (pm.L_FOOT, pm.R_FOOT) if pm.JOINT_NAMES[j] in virtual]
    if toes:  # a virtual toe rides on its ankle bone: where the evaluated ankle carries it
        tips = _carried(obj, [full[pm.JOINT_NAMES[pm.PARENTS[j]]] for j in toes], rest.heads[toes], frames)
        lowest = min(lowest, tips[..., 2].min())
        rest_lowest = min(rest_lowest, placement.to_world(mw, rest.heads[toes])[:, 2].min())
    pos = np.linalg.norm(got - want, axis=-1) / scale * 1e3
    return {
        "pos_mean_mm": float(pos.mean()), "pos_max_mm": float(pos.max()),
        "dir_mean_deg": float(d.mean()), "dir_max_deg": float(d.max()),
        "skipped_mean_deg": float(s.mean()), "skipped_max_deg": float(s.max()),
        "spine_dir_deg": float(up.max()),
        "lowest_foot_vs_rest_mm": float((lowest - rest_lowest) * 1e3),
    }  # fmt: skip


def _carried(obj, bones: list[str], points: np.ndarray, frames) -> np.ndarray:
    """World positions (T, len(bones), 3) of armature-space rest ``points`` carried by ``bones``' evaluated poses."""
    import bpy

    out = np.zeros((len(frames), len(bones), 3))
    for t, f in enumerate(frames):
        bpy.context.scene.frame_set(int(f))
        ob = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mw = np.array(ob.matrix_world)
        for k, (b, x) in enumerate(zip(bones, points, strict=True)):
            m = mw @ np.array(ob.pose.bones[b].matrix) @ np.linalg.inv(np.array(obj.data.bones[b].matrix_local))
            out[t, k] = m[:3, :3] @ x + m[:3, 3]
    return out


def rig_without(drop: tuple[str, ...]):
    """A Mixamo-named rig on the motion's own rest without the bones of ``drop`` (children re-parented up)."""
    import bpy
    import imported_rigs as ir
    from addon_helpers import target_rest_y

    from blender_addon import bone_names as bn
    from blender_addon import posemath as pm

    names = dict(bn.PRESETS["MIXAMO"])
    heads = pm.to_blender(target_rest_y(np.ones(22)))
    tails = ir._tails(heads)
    arm = bpy.data.armatures.new("Sparse")
    obj = bpy.data.objects.new("Sparse", arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    ebs = {}
    for j, joint in enumerate(pm.JOINT_NAMES):
        if joint in drop:
            continue
        eb = arm.edit_bones.new(names[joint])
        child = int(pm.PRIMARY_CHILD[j])
        while child >= 0 and pm.JOINT_NAMES[child] in drop:
            child = int(pm.PRIMARY_CHILD[child])
        eb.head, eb.tail = heads[j].tolist(), (heads[child] if child >= 0 else tails[j]).tolist()
        ebs[j] = eb
    for j, eb in ebs.items():
        p = int(pm.PARENTS[j])
        while p >= 0 and pm.JOINT_NAMES[p] in drop:
            p = int(pm.PARENTS[p])
        if p >= 0:
            eb.parent = ebs[p]
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj
