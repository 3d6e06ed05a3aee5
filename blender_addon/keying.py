"""Key an SMPL-22 armature from joint positions: one action and one NLA track per sample.

Keys are written in bulk (BLENDER.md §5): on 5.x every F-Curve is copied from a template
curve that already holds T keys (LINEAR, type GENERATED, VECTOR handle types), so a
channel costs one ``new_from_fcurve`` and one ``foreach_set`` of its values (plus two for
the handles with ``exact_handles``, computed in numpy exactly as ``FCurve.update()`` would).
``update()`` itself, the most expensive call per curve, is not needed: keys are written in
frame order and LINEAR keys ignore their handles. Without ``new_from_fcurve`` (4.2, whose
legacy ``Action.fcurves`` is used) each curve gets its keys added, values and flags set
with ``foreach_set`` and ``update()``, which also makes the handles exact.

Actions: 5.x layered actions with one slot named after the object (BLENDER.md §4:
another slot name can crash 5.0.1 on armatures); 4.2 legacy actions. Each action is
named after the prompt and tagged with ID properties. One NLA track per sample holds it
(so it is saved), the active sample's track is unmuted and its action is the armature's
active action; the others are muted. Whatever the object had before is stashed on a muted
track, as Blender does when an action is replaced.

A failure at any point removes everything this module created and restores the
object's animation data and the scene's frame range (``_Undo``).

The joints a sample was keyed from are kept with its action, so that it can be edited later
(``operators.MDD_OT_edit``), after a save and reload too: ``mdd_joints``, an ID property holding
the (T, 22, 3) float32 joints flat (an ``IDPropertyArray`` of typecode 'f': exact, no pickle, no
file beside the .blend; 50.5 KiB and ~20 µs to write per 196-frame sample), and ``mdd_frame_start``,
the scene frame of its first key (``source_joints``, ``motion_frame``).
"""

from __future__ import annotations

import re
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import bpy
import numpy as np

from . import placement
from . import posemath as pm
from .rig import rest_pose_of

__all__ = [
    "KeyedMotion", "SolvedMotion", "solve_motion", "write_motion", "key_motion", "activate_sample",
    "sample_actions", "shown_samples", "previous_samples", "replace_samples", "source_joints", "LAYERED", "FPS",
    "JOINTS_PROP", "first_frame",
]  # fmt: skip

LAYERED = bpy.app.version >= (4, 4, 0)  # layered actions (slots, layers, channelbags) since 4.4
FPS = 20  # HumanML3D's frame rate
_LINEAR, _GENERATED, _VECTOR = 1, 5, 2  # Keyframe.interpolation, .type, .handle_*_type enum values
STASH_TRACK = "[Action Stash]"
JOINTS_PROP, FRAME_START_PROP = "mdd_joints", "mdd_frame_start"  # a sample's source joints (module docstring)


@dataclass
class KeyedMotion:
    """What ``key_motion`` made: one action and one NLA track per sample."""

    obj: bpy.types.Object
    actions: list[bpy.types.Action]
    tracks: list[bpy.types.NlaTrack]
    location_bones: list[list[str]]  # per sample: bones that got location keys besides the pelvis
    residual_mm: np.ndarray  # (S, 22) head error with rotations alone (mm), before location keys
    batch: str = ""


@dataclass
class _Undo:
    """Records what keying changes, to put it back if keying fails."""

    obj: bpy.types.Object
    scene: bpy.types.Scene
    had_animation_data: bool = False
    action: bpy.types.Action | None = None
    slot: object = None
    frame_range: tuple[int, int, int, float, int] = (1, 250, 24, 1.0, 1)
    actions: list[bpy.types.Action] = field(default_factory=list)
    tracks: list[bpy.types.NlaTrack] = field(default_factory=list)
    rotation_modes: dict[str, str] = field(default_factory=dict)  # bones switched to QUATERNION
    locations: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # stale locations zeroed
    scales: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # stale pose scales reset to 1

    @classmethod
    def capture(cls, obj: bpy.types.Object, scene: bpy.types.Scene) -> _Undo:
        ad = obj.animation_data
        sc = scene
        u = cls(
            obj,
            scene,
            had_animation_data=ad is not None,
            frame_range=(sc.frame_start, sc.frame_end, sc.render.fps, sc.render.fps_base, sc.frame_current),
        )
        if ad is not None:
            u.action = ad.action
            u.slot = ad.action_slot if LAYERED else None
        return u

    def rollback(self) -> None:
        for bone, mode in self.rotation_modes.items():
            self.obj.pose.bones[bone].rotation_mode = mode
        for bone, loc in self.locations.items():
            self.obj.pose.bones[bone].location = loc
        for bone, scale in self.scales.items():
            self.obj.pose.bones[bone].scale = scale
        ad = self.obj.animation_data
        if ad is not None:
            for tr in reversed(self.tracks):
                ad.nla_tracks.remove(tr)
            if self.had_animation_data:
                ad.action = self.action
                if LAYERED and self.action is not None and self.slot is not None:
                    ad.action_slot = self.slot
            else:
                self.obj.animation_data_clear()
        for act in reversed(self.actions):
            bpy.data.actions.remove(act)
        sc = self.scene
        sc.frame_start, sc.frame_end, sc.render.fps, sc.render.fps_base, frame = self.frame_range
        sc.frame_set(frame)


class _Writer:
    """Writes F-Curves of T keys in bulk (see the module docstring)."""

    def __init__(self, obj: bpy.types.Object, frames: np.ndarray) -> None:
        self.obj = obj
        self.frames = frames.astype(np.float32)
        self.n = len(frames)
        self._co = np.empty((self.n, 2), np.float32)
        self._co[:, 0] = self.frames
        bag_fcurves = getattr(bpy.types, "ActionChannelbagFCurves", None)
        self._copy = LAYERED and bag_fcurves is not None and "new_from_fcurve" in bag_fcurves.bl_rna.functions
        self._linear = np.full(self.n, _LINEAR, np.int32)
        self._generated = np.full(self.n, _GENERATED, np.int32)
        self._scratch: bpy.types.Action | None = None
        self._templates: dict[int, bpy.types.FCurve] = {}

    def _template(self, index: int) -> bpy.types.FCurve:
        if index not in self._templates:
            if self._scratch is None:
                self._scratch, bag = self.new_action("mdd_template")
                self._bag = bag
            fc = self._bag.fcurves.new("mdd_template", index=index)
            self._init_keys(fc)
            fc.update()
            self._templates[index] = fc
        return self._templates[index]

    def _init_keys(self, fc: bpy.types.FCurve) -> None:
        kp = fc.keyframe_points
        kp.add(self.n)
        ints = np.empty(self.n, np.int32)
        kp.foreach_set("co", self._co.ravel())
        for prop, value in (("interpolation", _LINEAR), ("type", _GENERATED),
                            ("handle_left_type", _VECTOR), ("handle_right_type", _VECTOR)):  # fmt: skip
            ints.fill(value)
            kp.foreach_set(prop, ints)

    def new_action(self, name: str) -> tuple[bpy.types.Action, object]:
        """A new action and where its curves go (5.x: the channelbag of a slot named after the object)."""
        act = bpy.data.actions.new(name)
        if not LAYERED:
            return act, act
        slot = act.slots.new(id_type="OBJECT", name=self.obj.name)
        bag = act.layers.new("Layer").strips.new(type="KEYFRAME").channelbag(slot, ensure=True)
        return act, bag

    def write(self, target: object, groups: dict[str, object], path: str, index: int, group: str,
              values: np.ndarray, left: np.ndarray | None, right: np.ndarray | None) -> None:  # fmt: skip
        """One channel: ``values`` (T,), handles (T, 2) float32 or None to leave the template's."""
        co = self._co
        co[:, 1] = values
        if not self._copy:  # 4.2 (or no new_from_fcurve): BLENDER.md §5's path; update() makes the handles
            if LAYERED:
                fc = target.fcurves.new(path, index=index, group_name=group)
            else:
                fc = target.fcurves.new(path, index=index, action_group=group)
            kp = fc.keyframe_points
            kp.add(self.n)
            kp.foreach_set("co", co.ravel())
            kp.foreach_set("interpolation", self._linear)
            kp.foreach_set("type", self._generated)
            fc.update()
            return
        fc = target.fcurves.new_from_fcurve(self._template(index), data_path=path)
        if group not in groups:
            groups[group] = target.groups.new(group)
        fc.group = groups[group]
        kp = fc.keyframe_points
        kp.foreach_set("co", co.ravel())
        if left is not None:
            kp.foreach_set("handle_left", left.ravel())
            kp.foreach_set("handle_right", right.ravel())

    def close(self) -> None:
        if self._scratch is not None:
            bpy.data.actions.remove(self._scratch)
            self._scratch = None
            self._templates.clear()


def _channels(
    pose: pm.PoseChannels, s: int, loc_bones: Sequence[int], names: Sequence[str] = pm.JOINT_NAMES
) -> list[tuple[str, int, str, np.ndarray]]:
    """(data_path, index, group, values (T,)) for sample s: pelvis location, every quaternion, extra locations."""
    out = []
    for j in (pm.PELVIS, *loc_bones):
        name = names[j]
        for i in range(3):
            out.append((f'pose.bones["{name}"].location', i, name, pose.locations[s, :, j, i]))
    for j, name in enumerate(names):
        for i in range(4):
            out.append((f'pose.bones["{name}"].rotation_quaternion', i, name, pose.quaternions[s, :, j, i]))
    return out


def _fill_action(writer: _Writer, target: object, channels: list[tuple[str, int, str, np.ndarray]],
                 exact_handles: bool = True) -> None:  # fmt: skip
    values = np.stack([c[3] for c in channels]).astype(np.float32)  # (C, T)
    if exact_handles:
        left, right = (h.astype(np.float32) for h in pm.linear_handles(writer.frames, values))
    groups: dict[str, object] = {}
    for c, (path, index, group, _) in enumerate(channels):
        writer.write(target, groups, path, index, group, values[c],
                     left[c] if exact_handles else None, right[c] if exact_handles else None)  # fmt: skip


def _stash(ad: bpy.types.AnimData, action: bpy.types.Action, start: int) -> bpy.types.NlaTrack:
    tr = ad.nla_tracks.new()
    tr.name = STASH_TRACK
    tr.strips.new(action.name, start, action)
    tr.mute = True
    return tr


def _armature_space(obj: bpy.types.Object, joints_y: np.ndarray, rest: pm.RestPose) -> np.ndarray:
    """Y-up joints in metres, relative to ``obj`` -> its armature space (Blender axes).

    The motion stands upright in world space, placed at the object's origin and turned to
    face where the rig faces (``placement``); the object's rotation, scale (a rig in
    centimetres has scale 0.01) and parents are undone, so the motion still moves in metres.
    """
    return placement.armature_motion(joints_y, np.array(obj.matrix_world), rest.heads)


@dataclass(frozen=True)
class SolvedMotion:
    """Pose channels for every sample, solved for one armature (no Blender data touched)."""

    pose: pm.PoseChannels  # arrays (S, T, ...)
    location_bones: list[list[int]]  # per sample: bones keyed with locations besides the pelvis
    bone_names: tuple[str, ...] = pm.JOINT_NAMES  # the armature's bone for each SMPL joint

    @property
    def shape(self) -> tuple[int, int]:
        return self.pose.quaternions.shape[:2]


def solve_motion(
    obj: bpy.types.Object, joints: np.ndarray, *, in_place: bool = False, location_tolerance: float = 1e-4,
    exact_joints: bool = True,
) -> SolvedMotion:  # fmt: skip
    """Solve ``joints`` ((S, T, 22, 3) or (T, 22, 3), metres, Y up) for armature ``obj``.

    The joints are relative to the armature object: its location and rotation place the
    motion (a rig at the origin reproduces them in world space).

    ``exact_joints``: bones whose head would miss its joint by more than ``location_tolerance``
    metres with rotations alone (a rig whose proportions differ from the motion's, or a
    generated clip whose bone lengths vary) are marked for location keys, so the evaluated
    pose reproduces the joints. Without it only the root is located: a rotation animation
    on the rig's fixed skeleton, which other tools read (FBX importers and game engines
    drop per-bone location keys), at the cost of the bone-length differences.
    """
    joints = pm.check_joints(joints)
    if in_place:
        joints = pm.in_place(joints)
    rest = rest_pose_of(obj)
    pose = pm.solve_pose(_armature_space(obj, joints, rest), rest)
    tolerance = location_tolerance if exact_joints else np.inf
    loc_bones = [[j for j in range(1, pm.NUM_JOINTS) if pose.residual[s, j] > tolerance]
                 for s in range(joints.shape[0])]  # fmt: skip
    return SolvedMotion(pose, loc_bones)


def key_motion(
    obj: bpy.types.Object,
    joints: np.ndarray,
    *,
    name: str,
    scene: bpy.types.Scene | None = None,
    frame_start: int = 1,
    active: int = 0,
    in_place: bool = False,
    fit_scene: bool = True,
    location_tolerance: float = 1e-4,
    exact_joints: bool = True,
    exact_handles: bool = False,
    metadata: dict[str, object] | None = None,
    report: Callable[..., object] | None = None,
) -> KeyedMotion:
    """Key ``joints`` ((S, T, 22, 3) or (T, 22, 3), metres, Y up, 20 fps, relative to ``obj``) onto ``obj``.

    ``obj`` is an armature with the 22 SMPL bones (``rig.build_rig``). This is
    ``solve_motion`` then ``write_motion``; see them for the options. On any error the
    scene is left as it was.
    """
    if not name.strip():
        raise ValueError("name: must not be empty (actions are named after the prompt)")
    solved = solve_motion(obj, joints, in_place=in_place, location_tolerance=location_tolerance,
                          exact_joints=exact_joints)  # fmt: skip
    return write_motion(obj, solved, name=name, scene=scene, frame_start=frame_start, active=active,
                        fit_scene=fit_scene, exact_handles=exact_handles, metadata=metadata, report=report,
                        joints=joints)  # fmt: skip


def write_motion(
    obj: bpy.types.Object,
    solved: SolvedMotion,
    *,
    name: str,
    scene: bpy.types.Scene | None = None,
    frame_start: int = 1,
    active: int = 0,
    fit_scene: bool = True,
    exact_handles: bool = False,
    metadata: dict[str, object] | None = None,
    report: Callable[..., object] | None = None,
    joints: np.ndarray | None = None,
) -> KeyedMotion:
    """Write solved samples onto ``obj``: an action per sample, named after ``name``, on its own NLA track.

    Sample ``active`` is the one shown. ``fit_scene`` sets the scene to 20 fps and the
    clip's frame range. ``metadata`` goes into each action's ID properties. On any error
    nothing is changed.

    Handles: LINEAR keys are evaluated, baked and exported from their values alone, so by
    default the handles are not written (they are two of the three bulk writes per curve,
    half the write time) and keep the template curve's flat values until Blender
    recalculates them (editing the keys, ``FCurve.update()``). ``exact_handles=True``
    writes the VECTOR handles ``update()`` would compute.

    ``joints`` ((S, T, 22, 3), what was solved, before ``in_place``) are stored with each sample's action
    (``JOINTS_PROP``), so that it can be edited later.
    """
    pose, loc_bones = solved.pose, solved.location_bones
    n_samples, n_frames = solved.shape
    if joints is not None:
        joints = pm.check_joints(joints).astype(np.float32)
        if joints.shape[:2] != (n_samples, n_frames):
            raise ValueError(f"joints: expected {n_samples} samples of {n_frames} frames, got {joints.shape}")
    if not 0 <= active < n_samples:
        raise ValueError(f"active: sample {active} does not exist (there are {n_samples})")
    if not name.strip():
        raise ValueError("name: must not be empty (actions are named after the prompt)")
    scene = scene or bpy.context.scene
    frames = frame_start + np.arange(n_frames)
    batch = uuid.uuid4().hex[:12]
    undo = _Undo.capture(obj, scene)
    writer = _Writer(obj, frames)
    try:
        for bone in solved.bone_names:  # quaternion keys only drive bones in quaternion mode
            pb = obj.pose.bones[bone]
            if pb.rotation_mode != "QUATERNION":
                undo.rotation_modes[bone] = pb.rotation_mode
                pb.rotation_mode = "QUATERNION"
        located = {solved.bone_names[j] for bones in loc_bones for j in (pm.PELVIS, *bones)}
        for bone in set(solved.bone_names) - located:  # an unkeyed location (an earlier exact keying's last
            pb = obj.pose.bones[bone]  # frame) would stay on the bone and offset the rotations
            if any(pb.location):
                undo.locations[bone] = tuple(pb.location)
                pb.location = (0.0, 0.0, 0.0)
        for bone in solved.bone_names:  # likewise a pose scale, e.g. the last evaluated frame of an imported
            pb = obj.pose.bones[bone]  # character's own animation (GDQuest's Mannequiny: thigh.l 1.026)
            if tuple(pb.scale) != (1.0, 1.0, 1.0):
                undo.scales[bone] = tuple(pb.scale)
                pb.scale = (1.0, 1.0, 1.0)
        ad = obj.animation_data or obj.animation_data_create()
        if ad.action is not None and "mdd_batch" not in ad.action:
            undo.tracks.append(_stash(ad, ad.action, frame_start))
        slots = []
        for s in range(n_samples):
            act, target = writer.new_action(f"{name.strip()[:48]} [{s}]")
            undo.actions.append(act)
            act["mdd_prompt"], act["mdd_sample"], act["mdd_batch"] = name, s, batch
            for key, value in (metadata or {}).items():
                act[f"mdd_{key}"] = value
            act[FRAME_START_PROP] = int(frame_start)
            if joints is not None:
                act[JOINTS_PROP] = joints[s].ravel()  # a float32 buffer: an IDPropertyArray of typecode 'f'
            act.use_fake_user = True
            _fill_action(writer, target, _channels(pose, s, loc_bones[s], solved.bone_names), exact_handles)
            slots.append(act.slots[0] if LAYERED else None)
        for s, act in enumerate(undo.actions):
            tr = ad.nla_tracks.new()
            undo.tracks.append(tr)
            tr.name = act.name
            tr.strips.new(act.name, int(frame_start), act)
            tr.mute = s != active
        ad.action = undo.actions[active]
        if LAYERED:
            ad.action_slot = slots[active]
        if fit_scene:
            scene.render.fps, scene.render.fps_base = FPS, 1.0
            scene.frame_start, scene.frame_end = int(frames[0]), int(frames[-1])
        writer.close()
    except BaseException:
        writer.close()
        undo.rollback()
        raise
    if report is not None:
        extra = sorted({pm.JOINT_NAMES[j] for bones in loc_bones for j in bones})
        report({"INFO"}, f"Keyed {n_samples} sample(s) x {n_frames} frames on {obj.name!r}"
                         + (f"; location keys on {', '.join(extra)}" if extra else ""))  # fmt: skip
    return KeyedMotion(obj, list(undo.actions), list(undo.tracks[-n_samples:]),
                       [[pm.JOINT_NAMES[j] for j in b] for b in loc_bones], pose.residual * 1e3, batch)  # fmt: skip


def sample_actions(obj: bpy.types.Object, action: bpy.types.Action) -> list[tuple[bpy.types.NlaTrack, object]]:
    """The NLA tracks (with their action) of the samples keyed together with ``action``."""
    ad = obj.animation_data
    batch = action.get("mdd_batch") if action is not None else None
    if ad is None or batch is None:
        return []
    out = []
    for tr in ad.nla_tracks:
        for st in tr.strips:
            if st.action is not None and st.action.get("mdd_batch") == batch:
                out.append((tr, st.action))
    return out


def activate_sample(obj: bpy.types.Object, action: bpy.types.Action) -> None:
    """Show sample ``action``: make it the active action and unmute only its track among its batch."""
    tracks = sample_actions(obj, action)
    if not tracks:
        raise ValueError(f"action {getattr(action, 'name', action)!r}: not a sample keyed on {obj.name!r}")
    for tr, act in tracks:
        tr.mute = act != action
    obj.animation_data.action = action
    if LAYERED:
        obj.animation_data.action_slot = action.slots[0]


def shown_samples(obj: bpy.types.Object | None) -> tuple[bpy.types.Action | None, list[bpy.types.Action]]:
    """(the shown sample, every sample of its batch in sample order); (None, []) when the active action is not
    one this add-on keyed (what the panel lists to pick from)."""
    ad = getattr(obj, "animation_data", None)
    shown = ad.action if ad is not None else None
    if shown is None or "mdd_batch" not in shown:
        return None, []
    acts = sorted({act for _, act in sample_actions(obj, shown)}, key=lambda a: (a.get("mdd_sample", 0), a.name))
    return shown, acts


def _is_ours(action: bpy.types.Action | None, keep: str) -> bool:
    return action is not None and "mdd_batch" in action and action["mdd_batch"] != keep


def previous_samples(obj: bpy.types.Object, keep_batch: str = "") -> tuple[list[bpy.types.NlaTrack],
                                                                           list[bpy.types.Action]]:  # fmt: skip
    """The NLA tracks and actions this add-on keyed on ``obj`` (tagged ``mdd_batch``), batch ``keep_batch`` aside.

    A track counts only when every strip on it holds such an action: a track the user added a strip of their
    own to, and the stash of the user's action, are theirs.
    """
    ad = obj.animation_data
    if ad is None:
        return [], []
    tracks = [tr for tr in ad.nla_tracks if len(tr.strips) and all(_is_ours(st.action, keep_batch) for st in tr.strips)]
    actions = list(dict.fromkeys([st.action for tr in tracks for st in tr.strips]
                                 + ([ad.action] if _is_ours(ad.action, keep_batch) else [])))  # fmt: skip
    return tracks, actions


def replace_samples(keyed: KeyedMotion) -> list[str]:
    """Remove what this add-on keyed on ``keyed.obj`` before ``keyed`` (``previous_samples``); returns their names.

    Called once the new samples are keyed, so a failed generation or keying never loses the old ones. Tracks
    go; an action goes when nothing else uses it (another object's strip keeps it). The new actions and
    tracks then take the names Blender had to suffix (``walk [0].001`` -> ``walk [0]``).
    """
    obj = keyed.obj
    tracks, actions = previous_samples(obj, keep_batch=keyed.batch)
    ad = obj.animation_data
    names = [act.name for act in actions]
    for tr in tracks:
        ad.nla_tracks.remove(tr)
    for act in actions:
        if act.users <= int(act.use_fake_user):
            bpy.data.actions.remove(act)
    for act, tr in zip(keyed.actions, keyed.tracks, strict=True):
        plain = re.sub(r"\.\d{3,}$", "", act.name)  # names end in "[k]": a suffix is Blender's de-duplication
        if plain != act.name and plain not in bpy.data.actions:
            act.name = plain
            tr.name = act.name
            for st in tr.strips:
                st.name = act.name
    return names


def source_joints(action: bpy.types.Action) -> np.ndarray:
    """The joints (T, 22, 3) float32, metres, Y up, 20 fps, that sample ``action`` was keyed from (exactly).

    ValueError when the action holds none (keyed by an earlier version of the add-on, or not by it)."""
    name = getattr(action, "name", action)
    data = action.get(JOINTS_PROP) if action is not None else None
    if data is None:
        raise ValueError(f"action {name!r}: holds no generated joints (not a sample of this add-on, or keyed by an "
                         "earlier version); generate it again to edit it")
    flat = np.array(data, dtype=np.float32)
    per_frame = pm.NUM_JOINTS * 3
    if flat.ndim != 1 or len(flat) == 0 or len(flat) % per_frame:
        raise ValueError(f"action {name!r}: its {JOINTS_PROP!r} property is not (T, 22, 3) joints")
    return flat.reshape(-1, pm.NUM_JOINTS, 3)


def first_frame(action: bpy.types.Action) -> int:
    """The scene frame of a sample's first key: motion frame ``i`` is keyed at scene frame ``first_frame + i``."""
    if FRAME_START_PROP in action:
        return int(action[FRAME_START_PROP])
    return int(round(action.frame_range[0]))
