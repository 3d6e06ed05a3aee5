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
    preset: str  # what guess_mapping finds
    note: str
    missing: tuple[str, ...] = ()  # SMPL joints the rig has no bone for (virtual joints, sparse_rig)


CHARACTERS: tuple[Character, ...] = (
    Character(
        "male_base_mesh", "male_base_mesh.glb",
        "206cb651484baf9aaa29a030a38feecbe29575c3e1cbd820a58fa343c2ae14c4",
        "RIGIFY",
        "orange-juice-games' CC0 base mesh: a Rigify metarig with a one-bone neck (no spine.006), "
        "A-pose, facing +X, armature origin at the pelvis",
    ),
    Character(
        "mannequiny", "mannequiny-0.3.0.glb",
        "8005cc2ab9221ad605be2d1cbb89eea894583e72bd5f50a5fbe40243a64f0493",
        "UNREAL",
        "GDQuest's Mannequiny 0.3.0 (CC BY 4.0): Unreal-style names with '.l' sides, two spine bones "
        "(spine_01, spine_02: no third), so 21 of 22 joints map; spine2 is virtual (sparse_rig)",
        missing=("spine3",),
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
    if suffix in (".glb", ".gltf"):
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
    feet = [col[j] for j in (pm.L_ANKLE, pm.R_ANKLE, pm.L_FOOT, pm.R_FOOT)]
    rest_w = placement.to_world(mw, rest.heads[real])
    pos = np.linalg.norm(got - want, axis=-1) / scale * 1e3
    return {
        "pos_mean_mm": float(pos.mean()), "pos_max_mm": float(pos.max()),
        "dir_mean_deg": float(d.mean()), "dir_max_deg": float(d.max()),
        "skipped_mean_deg": float(s.mean()), "skipped_max_deg": float(s.max()),
        "spine_dir_deg": float(up.max()),
        "lowest_foot_vs_rest_mm": float((got[:, feet, 2].min() - rest_w[feet, 2].min()) * 1e3),
    }  # fmt: skip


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
