"""Export an animated armature: FBX and USD with Blender's exporters (BLENDER.md §7), BVH as the CLI writes it.

The meshes the armature deforms (a rig's proxy body or a user's character's own skin)
go into FBX and USD files with it, skinned; other meshes do not. Each export writes to a temporary file next
to the target and renames it, so a failed export leaves no half-written file. The selection, active object,
frame range, current frame and active sample are restored afterwards.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

import bpy
import numpy as np

from . import posemath as pm
from .keying import activate_sample
from .rig import is_smpl_rig

__all__ = ["FORMATS", "export_motion", "format_of"]

FORMATS = {".bvh": "BVH", ".fbx": "FBX", ".usd": "USD", ".usda": "USD", ".usdc": "USD"}


def format_of(path: str | os.PathLike[str]) -> str:
    """'BVH', 'FBX' or 'USD' from a file name; ValueError naming the path otherwise."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"{os.fspath(path)}: unknown export format {suffix!r}; use one of {', '.join(FORMATS)}")
    return FORMATS[suffix]


@contextlib.contextmanager
def _exporting(obj: bpy.types.Object, scene: bpy.types.Scene, frames: tuple[int, int],
               sample: bpy.types.Action | None) -> Iterator[None]:  # fmt: skip
    """Only ``obj`` (and the meshes it deforms) selected, ``obj`` active, the scene on ``frames``, ``sample`` shown;
    all restored on exit."""
    view_layer = bpy.context.view_layer
    selected = [o for o in view_layer.objects if o.select_get()]
    active = view_layer.objects.active
    old = (scene.frame_start, scene.frame_end, scene.frame_current)
    ad = obj.animation_data
    old_action = ad.action if ad is not None else None
    old_slot = ad.action_slot if ad is not None and hasattr(ad, "action_slot") else None
    old_mutes = [tr.mute for tr in ad.nla_tracks] if ad is not None else []
    try:
        for o in selected:
            o.select_set(False)
        for o in (obj, *_bodies(obj)):
            o.select_set(True)
        view_layer.objects.active = obj
        if sample is not None:
            activate_sample(obj, sample)
        scene.frame_start, scene.frame_end = frames
        scene.frame_set(frames[0])  # USD writes the current pose as restTransforms
        yield
    finally:
        if ad is not None:
            for tr, mute in zip(ad.nla_tracks, old_mutes, strict=False):
                tr.mute = mute
            if ad.action != old_action:
                ad.action = old_action
            if old_slot is not None and ad.action_slot != old_slot:
                ad.action_slot = old_slot
        for o in (obj, *_bodies(obj)):
            o.select_set(False)
        for o in selected:
            o.select_set(True)
        view_layer.objects.active = active
        scene.frame_start, scene.frame_end = old[0], old[1]
        scene.frame_set(old[2])


def _bodies(obj: bpy.types.Object) -> list[bpy.types.Object]:
    """The meshes ``obj`` deforms (an Armature modifier on it) in the view layer: a rig's proxy body
    (``rig.build_rig(..., proxy_mesh=True)``) or a user's character's own skin."""
    return [m for m in bpy.context.view_layer.objects if m.type == "MESH"
            and any(mod.type == "ARMATURE" and mod.object == obj for mod in m.modifiers)]  # fmt: skip


def smpl_bones(obj: bpy.types.Object, mapping: Mapping[str, str] | None = None) -> list[str]:
    """The armature's bone for each SMPL-22 joint: its own names on an SMPL-22 rig, else ``mapping``'s (the
    panel's bone map, batch ``--mapping``), else the guessed one's.

    ValueError (one line, naming the missing joints) when the bones cannot all be matched.
    """
    if is_smpl_rig(obj):
        return list(pm.JOINT_NAMES)
    from .retarget import guess_mapping, mapped_rest_pose

    if mapping is None:
        _, mapping = guess_mapping(obj)
    mapped_rest_pose(obj, mapping)  # raises for a mapping that misses joints or breaks the hierarchy
    return [mapping[j] for j in pm.JOINT_NAMES]


def _world_heads(obj: bpy.types.Object, scene: bpy.types.Scene, bones: list[str], frames: range) -> np.ndarray:
    """World heads (T, 22, 3), Y-up metres, of ``bones`` in the evaluated pose at ``frames``."""
    out = np.zeros((len(frames), len(bones), 3))
    for t, f in enumerate(frames):
        scene.frame_set(f)
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mw = np.array(ev.matrix_world)
        out[t] = np.array([ev.pose.bones[b].head for b in bones]) @ mw[:3, :3].T + mw[:3, 3]
    return pm.from_blender(out)


def _write_bvh(obj: bpy.types.Object, scene: bpy.types.Scene, tmp: str, frames: tuple[int, int],
               mapping: Mapping[str, str] | None = None) -> None:  # fmt: skip
    """The CLI's BVH (``mdd_core.export.bvh``: Y up, centimetres, SMPL-22 hierarchy) of the evaluated pose.

    Blender's own BVH exporter writes armature space (Z up for Blender rigs, metres), which
    BVH readers, Blender's importer at its defaults included, lay on its back. The rig's
    rest (world, Y up) gives the OFFSETs, so a rig keyed with rotations only is reproduced exactly.
    """
    from mdd_core.export.bvh import format_bvh

    bones = smpl_bones(obj, mapping)
    mw = np.array(obj.matrix_world)
    rest = pm.from_blender(np.array([obj.data.bones[b].head_local for b in bones]) @ mw[:3, :3].T + mw[:3, 3])
    joints = _world_heads(obj, scene, bones, range(frames[0], frames[1] + 1))
    fps = scene.render.fps / scene.render.fps_base
    text, _ = format_bvh(joints, fps, rest=rest, units="cm")
    Path(tmp).write_text(text, encoding="utf-8")


def _write(kind: str, tmp: str, frames: tuple[int, int], y_up: bool) -> None:
    if kind == "FBX":
        # The active sample is the one unmuted NLA strip (``_exporting``): exported strip by strip, its first
        # frame is FBX time 0, which Blender's importer (anim_offset 1) and engines read as frame 1, not 2.
        ad = bpy.context.view_layer.objects.active.animation_data
        strips = ad is not None and any(not tr.mute and len(tr.strips) for tr in ad.nla_tracks)
        result = bpy.ops.export_scene.fbx(
            filepath=tmp, use_selection=True, object_types={"ARMATURE", "MESH"}, bake_anim=True,
            bake_anim_use_all_actions=False, bake_anim_use_nla_strips=bool(strips), bake_anim_step=1.0,
            bake_anim_simplify_factor=0.0, bake_anim_force_startend_keying=True, add_leaf_bones=False,
        )  # fmt: skip
    else:
        options = dict(
            filepath=tmp, selected_objects_only=True, export_animation=True, export_armatures=True,
            only_deform_bones=False, export_materials=False, evaluation_mode="RENDER",
        )  # fmt: skip
        if y_up:
            options.update(convert_orientation=True, export_global_forward_selection="NEGATIVE_Z",
                           export_global_up_selection="Y")  # fmt: skip
        result = bpy.ops.wm.usd_export(**options)
    if "FINISHED" not in result:
        raise RuntimeError(f"Blender's {kind} exporter returned {sorted(result)}")


def export_motion(
    obj: bpy.types.Object,
    path: str | os.PathLike[str],
    *,
    scene: bpy.types.Scene | None = None,
    frame_range: tuple[int, int] | None = None,
    sample: bpy.types.Action | None = None,
    y_up: bool = False,
    mapping: Mapping[str, str] | None = None,
    report: Callable[..., object] | None = None,
) -> Path:
    """Write ``obj``'s animation to ``path`` (.bvh, .fbx, .usd/.usda/.usdc) and return the path.

    ``frame_range`` defaults to the scene's; ``sample`` (an action from ``key_motion``)
    exports that sample instead of the one shown. ``y_up`` writes USD with Y up (BVH is
    always Y up in centimetres, as the CLI writes it; FBX always Y up). USD files carry 20 time codes per second
    when the scene runs at 20 fps. ``mapping`` (SMPL joint -> bone) says which bones a BVH of a user's rig writes
    (None: the guessed ones).
    """
    scene = scene or bpy.context.scene
    out = Path(path)
    kind = format_of(out)
    if obj is None or obj.type != "ARMATURE":
        raise ValueError(f"{out}: nothing to export, {getattr(obj, 'name', obj)!r} is not an armature")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"{out}: folder {out.parent} does not exist")
    frames = frame_range or (scene.frame_start, scene.frame_end)
    if frames[1] < frames[0]:
        raise ValueError(f"frame_range: end {frames[1]} is before start {frames[0]}")
    tmp = out.with_name(f".{out.stem}.tmp-{uuid.uuid4().hex[:8]}{out.suffix}")
    try:
        with _exporting(obj, scene, (int(frames[0]), int(frames[1])), sample):
            if kind == "BVH":
                _write_bvh(obj, scene, str(tmp), (int(frames[0]), int(frames[1])), mapping)
            else:
                _write(kind, str(tmp), frames, y_up)
        if not tmp.is_file() or tmp.stat().st_size == 0:
            raise RuntimeError(f"{out}: Blender's {kind} exporter wrote nothing")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    if report is not None:
        report({"INFO"}, f"Exported {obj.name!r} to {out}")
    return out
