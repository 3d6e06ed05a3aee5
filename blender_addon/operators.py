"""Operators: poll, gather the settings, call the plain functions, report."""

from __future__ import annotations

import functools
import tempfile
import traceback
from collections.abc import Callable
from pathlib import Path

import bpy
import numpy as np
from bpy.props import EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from . import export, modal, posemath, render
from .generate import (
    EditRequest,
    Generated,
    GenerationCancelled,
    GenerationRequest,
    ModelUnavailableError,
    Request,
    find_generate_fn,
    generate_into_scene,
    start_job,
)
from .keying import JOINTS_PROP, activate_sample, first_frame, source_joints
from .properties import addon_name, bone_mapping, edit_range, extend_frames, length_frames, timeline_segments
from .retarget import motion_keyer
from .rig import build_rig, is_smpl_rig, remove_rig

__all__ = ["MDD_OT_generate", "MDD_OT_cancel_generate", "key_generated", "settings_request", "MDD_OT_edit",
           "edit_request", "shown_sample", "MDD_OT_create_rig",
           "MDD_OT_import_joints", "MDD_OT_export_motion", "MDD_OT_activate_sample",
           "MDD_OT_segment_add", "MDD_OT_segment_remove", "MDD_OT_segment_move", "MDD_OT_render_preview",
           "render_preview", "PREVIEW_IMAGE", "classes"]  # fmt: skip

_EXPECTED = (ValueError, OSError, RuntimeError, ModelUnavailableError)


def _prefs(context: bpy.types.Context) -> object | None:
    addon = context.preferences.addons.get(addon_name())
    return addon.preferences if addon is not None else None


def _fail(op: bpy.types.Operator, err: BaseException) -> set[str]:
    traceback.print_exc()
    op.report({"ERROR"}, str(err))
    return {"CANCELLED"}


def _keyer(context: bpy.types.Context):
    """``key_motion`` for SMPL-22 rigs, else ``retarget_motion`` with the panel's bone map and foot lock."""
    s = context.scene.mdd
    return motion_keyer(mapping=bone_mapping(s), foot_lock=s.foot_lock, exact_joints=s.exact_joints)


def _sampling(s: bpy.types.PropertyGroup) -> dict[str, object]:
    return {"samples": s.samples, "seed": s.seed, "scale": None if s.use_model_defaults else s.guidance_scale,
            "steps": None if s.use_model_defaults else s.steps}


def settings_request(context: bpy.types.Context) -> GenerationRequest:
    """The panel's settings as the project's one request: one prompt, or the timeline's segments
    (``Scene.mdd.mode``). Guidance scale and steps are the model's own unless the panel overrides them."""
    s = context.scene.mdd
    options = _sampling(s)
    if s.mode == "TIMELINE":
        return GenerationRequest(timeline_segments(s), overlap=s.overlap, **options)
    return GenerationRequest(((s.prompt.strip(), length_frames(s)),), **options)


def _backend(context: bpy.types.Context) -> tuple[str, str, str]:
    """(model folder, device, worker Python) from the add-on's preferences ('' = the defaults)."""
    prefs = _prefs(context)
    model_dir = bpy.path.abspath(prefs.model_dir) if prefs is not None and prefs.model_dir else ""
    python = bpy.path.abspath(prefs.worker_python) if prefs is not None and prefs.worker_python else ""
    return model_dir, getattr(prefs, "device", "CPU"), python


def key_generated(context: bpy.types.Context, request: Request, joints: np.ndarray | Generated, report=None, *,
                  target: str | None = None) -> str:  # fmt: skip
    """Key finished joints (or a ``Generated``: with the model's contacts, for the foot lock) onto the panel's
    target (or a new rig); returns the message for the report.

    An edit (``EditRequest``) goes onto the armature named ``target`` (the one edited, whatever the panel shows
    now) as a new batch of samples beside the source's; Replace never applies to it."""
    s = context.scene.mdd
    obj, replace = s.target, s.regenerate == "REPLACE"
    if isinstance(request, EditRequest):
        obj, replace = bpy.data.objects.get(target or "") if target else s.target, False
        if obj is None:
            raise ValueError(f"Edit: the armature {target!r} is gone; nothing was keyed")
    keyed = generate_into_scene(context.scene, request, lambda *_: joints, target=obj, keyer=_keyer(context),
                                report=report, in_place=s.in_place, replace=replace,
                                proxy_mesh=s.proxy_mesh)  # fmt: skip
    s.target = keyed.obj
    message = f"{len(keyed.actions)} sample(s) keyed on {keyed.obj.name}: {', '.join(a.name for a in keyed.actions)}"
    if isinstance(request, EditRequest):
        a, b = request.range
        first = first_frame(keyed.actions[0])
        message += f"; scene frames {first + a}-{first + b - 1} generated from {request.prompt.strip()!r}"
    if request.markers:
        message += f"; {len(request.segments)} segment(s), {request.frames} frames, markers at frames " + \
            ", ".join(str(1 + f) for f in request.starts)
    return message


def _run_blocking(op: bpy.types.Operator, context: bpy.types.Context,
                  make_request: Callable[[], tuple[Request, str | None]]) -> set[str]:
    """Generate or edit to the end, then key: ``make_request()`` gives the request and the armature to key onto
    (None: the panel's target). One report; a cancel is a warning, an expected failure an error."""
    try:
        request, target = make_request()
        model_dir, device, python = _backend(context)
        joints = find_generate_fn(model_dir, device, worker_python=python)(request, None)
        op.report({"INFO"}, key_generated(context, request, joints, report=op.report, target=target))
    except GenerationCancelled as err:
        op.report({"WARNING"}, str(err))
        return {"CANCELLED"}
    except _EXPECTED as err:
        return _fail(op, err)
    return {"FINISHED"}


class _ModalJob:
    """The modal half of Generate and Edit: a worker job advanced by a timer, Blender's progress bar, Esc."""

    def _start_modal(self, context: bpy.types.Context,
                     make_request: Callable[[], tuple[Request, str | None]]) -> set[str]:
        model_dir, device, python = _backend(context)
        try:
            request, target = make_request()
            job = start_job(request, model_dir, device, python)
        except _EXPECTED as err:
            return _fail(self, err)
        done = functools.partial(_done, request=request, report=self.report, target=target)
        self._run = modal.ModalGeneration(job, done, report=self.report, progress=modal.BlenderProgress(context),
                                          expected=_EXPECTED)  # fmt: skip
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        return self._run.step(context, event.type)

    def cancel(self, context: bpy.types.Context) -> None:
        self._run.close()  # Blender ended the operator (file load, window closed)


class MDD_OT_generate(_ModalJob, bpy.types.Operator):
    """Generate motions from the prompt or the timeline; each sample gets its own action and NLA track"""

    bl_idname = "mdd.generate"
    bl_label = "Generate"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if context.scene is None or modal.active() is not None:
            return False
        s = context.scene.mdd
        return len(s.segments) > 0 if s.mode == "TIMELINE" else bool(s.prompt.strip())

    def execute(self, context: bpy.types.Context) -> set[str]:
        """Blocking: background mode and scripts. In process when torch and mdd_core import here, else the worker."""
        return _run_blocking(self, context, lambda: (settings_request(context).check(), None))

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        """Non-blocking (the UI): a worker job, a modal timer, progress; Esc or Cancel stops it."""
        if bpy.app.background:
            return self.execute(context)
        return self._start_modal(context, lambda: (settings_request(context), None))


def _done(context: bpy.types.Context, joints: Generated, *, request: Request, report,
          target: str | None = None) -> str:  # fmt: skip
    return key_generated(context, request, joints, report=report, target=target)


def shown_sample(context: bpy.types.Context) -> bpy.types.Action | None:
    """The target's shown action when it is a sample this add-on keyed (else None): what Edit edits."""
    obj = context.scene.mdd.target
    ad = obj.animation_data if obj is not None and obj.type == "ARMATURE" else None
    act = ad.action if ad is not None else None
    return act if act is not None and "mdd_batch" in act else None


def edit_request(context: bpy.types.Context, kind: str) -> EditRequest:
    """The panel's edit of the target's shown sample, checked: ``kind`` "RANGE" regenerates the preview range
    (else the scene's frame range), "EXTEND" adds ``extend_seconds``; sampling as Generate's.

    Scene frames map to the sample's motion frames by its first key (``keying.first_frame``: frame 1 for a
    generated sample), one scene frame per motion frame (keys are at 20 fps, one per frame, whatever the scene's
    fps). ValueError naming the range in scene frames, and the plan's reason, when it cannot be edited."""
    s = context.scene.mdd
    act = shown_sample(context)
    if act is None:
        what = "no target" if s.target is None else f"{s.target.name!r} shows no generated sample"
        raise ValueError(f"Edit: {what}; generate a motion (or show a sample) first")
    joints = source_joints(act)
    first, frames = first_frame(act), len(joints)
    options = {**_sampling(s), "source": act.name}
    if kind == "EXTEND":
        request = EditRequest("extend", s.edit_prompt, joints, new_frames=extend_frames(s), **options)
        where = f"Extend {act.name!r} by {s.extend_seconds:g} s"
    else:
        start, end, which = edit_range(context.scene)
        where = f"Edit {act.name!r}, frames {start}-{end} ({which})"
        begin, stop = start - first, end + 1 - first
        if begin < 0 or stop > frames:
            raise ValueError(f"{where}: outside the sample (frames {first}-{first + frames - 1}); set the preview "
                             "range to the part to regenerate")  # fmt: skip
        if (begin, stop) == (0, frames):
            raise ValueError(f"{where}: the whole sample; set the preview range (or the scene range) to the part "
                             "to regenerate, or Generate a new motion")  # fmt: skip
        request = EditRequest("edit", s.edit_prompt, joints, begin=begin, end=stop, **options)
    try:
        return request.check()
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None


class MDD_OT_edit(_ModalJob, bpy.types.Operator):
    """Regenerate the preview range (or the scene range) of the shown sample from the edit prompt, or extend it;
    the result is a new sample on the same armature"""

    bl_idname = "mdd.edit"
    bl_label = "Edit Motion"
    bl_options = {"REGISTER", "UNDO"}

    kind: EnumProperty(
        name="Edit", items=(("RANGE", "Regenerate Range", "Regenerate the preview range (or the scene range)"),
                            ("EXTEND", "Extend", "Add motion after the sample's end")),
    )  # fmt: skip

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if context.scene is None or modal.active() is not None or not context.scene.mdd.edit_prompt.strip():
            return False
        act = shown_sample(context)
        return act is not None and JOINTS_PROP in act

    def execute(self, context: bpy.types.Context) -> set[str]:
        """Blocking (background mode, scripts): in process when torch and mdd_core import here, else the worker."""
        return _run_blocking(self, context, lambda: (edit_request(context, self.kind), context.scene.mdd.target.name))

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        """Non-blocking (the UI): the worker's edit command through Generate's modal machinery."""
        if bpy.app.background:
            return self.execute(context)
        return self._start_modal(context, lambda: (edit_request(context, self.kind), context.scene.mdd.target.name))


class MDD_OT_cancel_generate(bpy.types.Operator):
    """Stop the running generation; the scene stays as it was"""

    bl_idname = "mdd.cancel_generate"
    bl_label = "Cancel"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return modal.active() is not None

    def execute(self, context: bpy.types.Context) -> set[str]:
        modal.active().cancel()
        return {"FINISHED"}


class MDD_OT_create_rig(bpy.types.Operator):
    """Create an SMPL-22 armature from the skeleton template (T-pose, template bone lengths)"""

    bl_idname = "mdd.create_rig"
    bl_label = "Create SMPL-22 Rig"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            obj = build_rig(context.scene, report=self.report, proxy_mesh=context.scene.mdd.proxy_mesh)
        except _EXPECTED as err:
            return _fail(self, err)
        context.scene.mdd.target = obj
        return {"FINISHED"}


class MDD_OT_import_joints(bpy.types.Operator, ImportHelper):
    """Key joint positions from a .npy file ((T, 22, 3) or (S, T, 22, 3), metres, Y up, 20 fps)"""

    bl_idname = "mdd.import_joints"
    bl_label = "Import Joints (.npy)"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".npy"
    filter_glob: StringProperty(default="*.npy", options={"HIDDEN"})

    def execute(self, context: bpy.types.Context) -> set[str]:
        s = context.scene.mdd
        path = Path(self.filepath)
        created = None
        try:
            joints = posemath.check_joints(np.load(path, allow_pickle=False), name=str(path))
            target = s.target
            if target is None:
                created = target = build_rig(context.scene, posemath.fit_rest_joints(joints), proxy_mesh=s.proxy_mesh)
            _keyer(context)(target, joints, name=path.stem, scene=context.scene, in_place=s.in_place,
                            report=self.report)  # fmt: skip
        except _EXPECTED as err:
            if created is not None:
                remove_rig(created)
            return _fail(self, err)
        s.target = target
        return {"FINISHED"}


class MDD_OT_export_motion(bpy.types.Operator, ExportHelper):
    """Export the target armature's shown sample as BVH, FBX or USD (by file extension)"""

    bl_idname = "mdd.export_motion"
    bl_label = "Export Motion"

    filename_ext = ".fbx"
    check_extension = False  # the extension picks the format
    filter_glob: StringProperty(default="*.bvh;*.fbx;*.usd;*.usda;*.usdc", options={"HIDDEN"})

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = context.scene.mdd.target or context.active_object
        return obj is not None and obj.type == "ARMATURE"

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.scene.mdd.target or context.active_object
        try:
            export.export_motion(obj, self.filepath, scene=context.scene, mapping=bone_mapping(context.scene.mdd),
                                 report=self.report)  # fmt: skip
        except _EXPECTED as err:
            return _fail(self, err)
        return {"FINISHED"}


class MDD_OT_activate_sample(bpy.types.Operator):
    """Show one generated sample: make its action active and unmute only its NLA track"""

    bl_idname = "mdd.activate_sample"
    bl_label = "Show Sample"
    bl_options = {"REGISTER", "UNDO"}

    action: StringProperty(name="Action", description="Name of the sample's action")

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.scene.mdd.target or context.active_object
        act = bpy.data.actions.get(self.action)
        if obj is None or act is None:
            self.report({"ERROR"}, f"No armature or no action named {self.action!r}")
            return {"CANCELLED"}
        try:
            activate_sample(obj, act)
        except _EXPECTED as err:
            return _fail(self, err)
        return {"FINISHED"}


class MDD_OT_segment_add(bpy.types.Operator):
    """Add a timeline segment after the selected one (a copy of it; the first one takes the prompt)"""

    bl_idname = "mdd.segment_add"
    bl_label = "Add Segment"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        s = context.scene.mdd
        rows = s.segments
        source = rows[s.segment_index] if 0 <= s.segment_index < len(rows) else None
        row = rows.add()
        if source is not None:
            row.prompt, row.seconds = source.prompt, source.seconds
        else:
            row.prompt = s.prompt
        where = s.segment_index + 1 if source is not None else len(rows) - 1
        rows.move(len(rows) - 1, where)
        s.segment_index = where
        return {"FINISHED"}


class MDD_OT_segment_remove(bpy.types.Operator):
    """Remove the selected timeline segment"""

    bl_idname = "mdd.segment_remove"
    bl_label = "Remove Segment"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        s = context.scene.mdd
        return 0 <= s.segment_index < len(s.segments)

    def execute(self, context: bpy.types.Context) -> set[str]:
        s = context.scene.mdd
        s.segments.remove(s.segment_index)
        s.segment_index = max(0, min(s.segment_index, len(s.segments) - 1))
        return {"FINISHED"}


class MDD_OT_segment_move(bpy.types.Operator):
    """Move the selected timeline segment earlier or later"""

    bl_idname = "mdd.segment_move"
    bl_label = "Move Segment"
    bl_options = {"REGISTER", "UNDO"}

    direction: EnumProperty(items=(("UP", "Up", "Earlier"), ("DOWN", "Down", "Later")), name="Direction")

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        s = context.scene.mdd
        return 0 <= s.segment_index < len(s.segments) and len(s.segments) > 1

    def execute(self, context: bpy.types.Context) -> set[str]:
        s = context.scene.mdd
        to = s.segment_index + (-1 if self.direction == "UP" else 1)
        if not 0 <= to < len(s.segments):
            return {"CANCELLED"}
        s.segments.move(s.segment_index, to)
        s.segment_index = to
        return {"FINISHED"}


PREVIEW_IMAGE = "MDD Preview"
PREVIEW_FRAMES, PREVIEW_SIZE = 4, 128  # a 2 x 2 grid: square, as the panel's icon box is


def _shown_frames(obj: bpy.types.Object, scene: bpy.types.Scene) -> tuple[int, int]:
    """The frames of the rig's active action (the shown sample), else the scene's range."""
    act = obj.animation_data.action if obj.animation_data is not None else None
    if act is not None:
        start, end = act.frame_range
        return int(round(start)), int(round(end))
    return scene.frame_start, scene.frame_end


def rig_joints(obj: bpy.types.Object, scene: bpy.types.Scene, frames: np.ndarray) -> np.ndarray:
    """World joint positions (len(frames), 22, 3), Y up, of an SMPL-22 rig's evaluated pose; the frame is restored."""
    current = scene.frame_current
    out = np.zeros((len(frames), posemath.NUM_JOINTS, 3))
    try:
        for t, f in enumerate(frames):
            scene.frame_set(int(f))
            ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
            mw = np.array(ev.matrix_world)
            heads = np.array([ev.pose.bones[n].head for n in posemath.JOINT_NAMES])
            out[t] = heads @ mw[:3, :3].T + mw[:3, 3]
    finally:
        scene.frame_set(current)
    return posemath.from_blender(out)


def _read_png(path: Path) -> np.ndarray:
    """(h, w, 4) float32 pixels of a PNG, bottom row first (as ``Image.pixels``); the loaded image is removed."""
    img = bpy.data.images.load(str(path), check_existing=False)
    try:
        w, h = img.size
        px = np.zeros(w * h * 4, dtype=np.float32)
        img.pixels.foreach_get(px)
    finally:
        bpy.data.images.remove(img)
    return px.reshape(h, w, 4)


def render_preview(obj: bpy.types.Object, scene: bpy.types.Scene, *, frames: int = PREVIEW_FRAMES,
                   size: int = PREVIEW_SIZE) -> bpy.types.Image:  # fmt: skip
    """Render the rig's shown sample at ``frames`` (4) frames into the image ``PREVIEW_IMAGE``: a 2 x 2 grid.

    Workbench's body of capsules (``render.FrameRenderer``) placed from the rig's evaluated joints.
    Raises before touching the scene when the rig is not SMPL-22 or Workbench cannot run here.
    """
    if not is_smpl_rig(obj):
        raise ValueError(f"object {getattr(obj, 'name', obj)!r}: the preview needs an SMPL-22 rig (Create SMPL-22 Rig)")
    render.check_egl()
    cols = int(np.ceil(np.sqrt(frames)))
    rows = int(np.ceil(frames / cols))
    start, end = _shown_frames(obj, scene)
    picks = start + render.sample_frames(end - start + 1, frames)
    joints = rig_joints(obj, scene, picks)
    grid = np.zeros((rows * size, cols * size, 4), dtype=np.float32)
    grid[..., :3], grid[..., 3] = render.BACKGROUND, 1.0
    had_result = any(i.type == "RENDER_RESULT" for i in bpy.data.images)
    with tempfile.TemporaryDirectory(prefix="mdd_preview_") as tmp:
        paths = render.render_joints(joints, Path(tmp) / "frames", render.RenderSettings(frames=frames, size=size))
        for k, path in enumerate(paths):
            r, c = divmod(k, cols)
            y0 = (rows - 1 - r) * size  # pixels run bottom-up: the first frame goes top left
            grid[y0:y0 + size, c * size:(c + 1) * size] = _read_png(path)
    if not had_result:  # the renders made Blender's "Render Result" image; the user had none
        for i in [i for i in bpy.data.images if i.type == "RENDER_RESULT"]:
            bpy.data.images.remove(i)
    img = bpy.data.images.get(PREVIEW_IMAGE)
    if img is not None and tuple(img.size) != (cols * size, rows * size):
        bpy.data.images.remove(img)
        img = None
    if img is None:
        img = bpy.data.images.new(PREVIEW_IMAGE, cols * size, rows * size, alpha=False)
    img.pixels.foreach_set(grid.ravel())
    img.update()
    # The panel's icon is drawn from the preview, which Blender would otherwise make later (and never
    # in background mode); writing its pixels makes it this grid at once.
    preview = img.preview_ensure()
    preview.image_size = (cols * size, rows * size)
    preview.image_pixels_float.foreach_set(grid.ravel())
    return img


class MDD_OT_render_preview(bpy.types.Operator):
    """Render the shown sample at four frames (Workbench) into the panel's preview"""

    bl_idname = "mdd.render_preview"
    bl_label = "Render Preview"

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.scene.mdd.target or context.active_object
        try:
            img = render_preview(obj, context.scene)
        except _EXPECTED as err:
            self.report({"ERROR"}, str(err))  # one line: a missing libEGL is not a bug to trace
            return {"CANCELLED"}
        self.report({"INFO"}, f"Preview of {obj.name}: {img.size[0]} x {img.size[1]} px in image {img.name!r}")
        return {"FINISHED"}


classes = (MDD_OT_generate, MDD_OT_edit, MDD_OT_cancel_generate, MDD_OT_create_rig, MDD_OT_import_joints,
           MDD_OT_export_motion, MDD_OT_activate_sample, MDD_OT_segment_add,
           MDD_OT_segment_remove, MDD_OT_segment_move, MDD_OT_render_preview)  # fmt: skip
