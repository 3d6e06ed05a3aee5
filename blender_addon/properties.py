"""Scene settings (``Scene.mdd``) and add-on preferences. No ``bpy.data`` writes here."""

from __future__ import annotations

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from mdd_core.request import DEFAULT_OVERLAP_TOKENS, MAX_TIMELINE_SECONDS

from .bone_names import PRESET_ITEMS
from .keying import FPS
from .python_check import cached_status

__all__ = ["MDD_PG_bone_pair", "MDD_PG_segment", "MDD_PG_settings", "MDD_AddonPreferences", "classes",
           "length_frames", "segment_frames", "timeline_segments", "addon_name", "bone_mapping", "extend_frames",
           "edit_range"]  # fmt: skip

MIN_FRAMES, MAX_FRAMES, FRAMES_PER_TOKEN = 40, 196, 4  # SPEC §8: 40..196 frames, a multiple of 4


def addon_name() -> str:
    """The add-on's module name: ``blender_addon`` on the legacy path, ``bl_ext.<repo>.<id>`` as an extension."""
    return __package__


def _is_armature(_self: object, obj: bpy.types.Object) -> bool:
    return obj.type == "ARMATURE"


class MDD_PG_bone_pair(bpy.types.PropertyGroup):
    """One row of the retargeting map: an SMPL joint and the target bone that follows it."""

    joint: StringProperty(name="Joint", description="SMPL-22 joint")
    bone: StringProperty(name="Bone", description="Bone of the target armature that follows this joint")


class MDD_PG_segment(bpy.types.PropertyGroup):
    """One row of the timeline: a prompt and how long it lasts."""

    prompt: StringProperty(name="Prompt", description="Text describing this part of the motion",
                           default="a person walks forward")  # fmt: skip
    seconds: FloatProperty(
        name="Seconds", description="How long this prompt lasts (at least 2 s; rounded to 0.2 s, one token)",
        min=MIN_FRAMES / FPS, max=MAX_TIMELINE_SECONDS, default=4.0, step=20, precision=1, unit="TIME_ABSOLUTE",
    )  # fmt: skip


class MDD_PG_settings(bpy.types.PropertyGroup):
    """What the panel's Generate button uses."""

    mode: EnumProperty(
        name="Mode", description="One prompt, or several prompts in sequence (a timeline)",
        items=(("PROMPT", "Prompt", "One prompt, 2 to 9.8 s"),
               ("TIMELINE", "Timeline", "Prompts in sequence, each at least 2 s, up to 10 minutes in all")),
        default="PROMPT",
    )  # fmt: skip
    prompt: StringProperty(name="Prompt", description="Text describing the motion", default="a person walks forward")
    segments: CollectionProperty(type=MDD_PG_segment, name="Timeline", description="Prompts in sequence")
    segment_index: IntProperty(name="Segment", description="The selected segment", min=0, default=0)
    overlap: IntProperty(
        name="Overlap", description="Tokens (4 frames each) at each window's start kept from the previous window, "
        "so that the motion continues across windows", min=0, max=39, default=DEFAULT_OVERLAP_TOKENS,
    )  # fmt: skip
    length_unit: EnumProperty(
        name="Length in",
        description="Give the motion's length in seconds or in frames (20 fps)",
        items=(("SECONDS", "Seconds", "Length in seconds"), ("FRAMES", "Frames", "Length in frames at 20 fps")),
        default="SECONDS",
    )
    length_seconds: FloatProperty(
        name="Seconds", description="Motion length in seconds (2 to 9.8 s at 20 fps)",
        min=MIN_FRAMES / FPS, max=MAX_FRAMES / FPS, default=4.0, step=20, precision=1, unit="TIME_ABSOLUTE",
    )  # fmt: skip
    length_frames: IntProperty(
        name="Frames", description="Motion length in frames at 20 fps (40 to 196, rounded to a multiple of 4)",
        min=MIN_FRAMES, max=MAX_FRAMES, default=80, step=4,
    )  # fmt: skip
    use_model_defaults: BoolProperty(
        name="Model's guidance and steps", default=True,
        description="Use the guidance scale and sampling steps the model ships with (its model_index.json), as the "
        "command line does; untick to set them here",
    )  # fmt: skip
    guidance_scale: FloatProperty(
        name="Guidance", description="Classifier-free guidance scale s (0 = plain conditional sampling)",
        min=0.0, soft_max=10.0, max=50.0, default=2.5,
    )  # fmt: skip
    samples: IntProperty(name="Samples", description="How many variations to generate", min=1, max=16, default=3)
    seed: IntProperty(name="Seed", description="Random seed; the same seed repeats the result", min=0, default=0)
    steps: IntProperty(name="Steps", description="Diffusion sampling steps (fewer is faster; the default model's "
                       "benchmark is as good at 10 as at 100)", min=1, max=100, default=10)  # fmt: skip
    target: PointerProperty(
        name="Target", type=bpy.types.Object, poll=_is_armature,
        description="Armature to animate; leave empty to create an SMPL-22 rig",
    )  # fmt: skip
    regenerate: EnumProperty(
        name="On regenerate", description="What generating again does to the samples keyed on the target before",
        items=(("ADD", "Add", "Keep the earlier samples as muted NLA tracks beside the new ones"),
               ("REPLACE", "Replace", "Remove the samples this add-on keyed on the target before (their tracks and "
                "actions), once the new ones are keyed; the user's own actions and tracks stay")),
        default="ADD",
    )  # fmt: skip
    in_place: BoolProperty(name="In place", description="Remove the horizontal root motion", default=False)
    exact_joints: BoolProperty(
        name="Exact joints", default=True,
        description="SMPL-22 rig: location keys on bones whose length varies in the clip, so every joint is exact; "
                    "off: rotations on the rig's fixed skeleton (root location only), as other tools read them",
    )  # fmt: skip
    proxy_mesh: BoolProperty(name="Proxy mesh", default=False,
                             description="Give an SMPL-22 rig this add-on creates (Create Rig, Generate, "
                                         "Import Joints) a skinned mannequin body")  # fmt: skip
    preset: EnumProperty(
        name="Bone names", description="Which names to look for when filling the bone map",
        items=PRESET_ITEMS, default="AUTO",
    )  # fmt: skip
    bone_map: CollectionProperty(
        type=MDD_PG_bone_pair, name="Bone map", description="SMPL joint -> target bone, for non-SMPL armatures"
    )
    foot_lock: BoolProperty(name="Foot lock", description="Pin feet in contact when retargeting", default=True)
    edit_prompt: StringProperty(
        name="Edit prompt", default="a person jumps",
        description="Text describing the regenerated range, or the motion added by Extend",
    )  # fmt: skip
    extend_seconds: FloatProperty(
        name="Seconds", description="How much motion Extend adds after the shown sample (0.4 s to 9 s, rounded to "
        "0.2 s, one token)", min=0.4, max=9.0, default=2.0, step=20, precision=1, unit="TIME_ABSOLUTE",
    )  # fmt: skip


class MDD_AddonPreferences(bpy.types.AddonPreferences):
    """Where the model is and what runs it."""

    bl_idname = __package__

    model_dir: StringProperty(
        name="Model folder", subtype="DIR_PATH", default="",
        description="Folder of an MDD pipeline (model_index.json and its components)",
    )  # fmt: skip
    device: EnumProperty(
        name="Device", description="Where the model runs",
        items=(("CPU", "CPU", "Run on the CPU"), ("GPU", "GPU", "Run on a CUDA GPU when one is available")),
        default="CPU",
    )  # fmt: skip
    worker_python: StringProperty(
        name="Worker Python", subtype="FILE_PATH", default="",
        description="A Python with mdd-motion installed (pip install mdd-motion: mdd_core, torch, the default model), "
                    "or the project's .venv/bin/python; used when Blender's own Python cannot run the model",
    )  # fmt: skip

    def draw(self, _context: bpy.types.Context) -> None:
        col = self.layout.column()
        col.prop(self, "model_dir")
        col.prop(self, "device")
        col.prop(self, "worker_python")
        status = cached_status(bpy.path.abspath(self.worker_python) if self.worker_python else "",
                               bpy.path.abspath(self.model_dir) if self.model_dir else "")
        col.label(text=status.line, icon="CHECKMARK" if status.ready else "ERROR")


def length_frames(settings: MDD_PG_settings) -> int:
    """The requested length in frames: 40..196, rounded to the nearest multiple of 4."""
    raw = settings.length_frames if settings.length_unit == "FRAMES" else round(settings.length_seconds * FPS)
    n = FRAMES_PER_TOKEN * round(raw / FRAMES_PER_TOKEN)
    return int(min(MAX_FRAMES, max(MIN_FRAMES, n)))


def segment_frames(seconds: float) -> int:
    """A segment's length in frames: at least 40, rounded to the nearest multiple of 4 (one token, 0.2 s)."""
    n = FRAMES_PER_TOKEN * round(seconds * FPS / FRAMES_PER_TOKEN)
    return int(max(MIN_FRAMES, n))


def timeline_segments(settings: MDD_PG_settings) -> tuple[tuple[str, int], ...]:
    """The timeline's rows as ((prompt, frames), ...)."""
    return tuple((row.prompt, segment_frames(row.seconds)) for row in settings.segments)


def extend_frames(settings: MDD_PG_settings) -> int:
    """Extend's length in frames: the nearest multiple of 4 (the edit plan refuses what is too short or long)."""
    return int(FRAMES_PER_TOKEN * round(settings.extend_seconds * FPS / FRAMES_PER_TOKEN))


def edit_range(scene: bpy.types.Scene) -> tuple[int, int, str]:
    """(first, last, which) scene frames Regenerate Range replaces, both included: the preview range when it is
    on, else the scene's frame range (``which``: "preview range" or "scene range")."""
    if scene.use_preview_range:
        return scene.frame_preview_start, scene.frame_preview_end, "preview range"
    return scene.frame_start, scene.frame_end, "scene range"


def bone_mapping(settings: MDD_PG_settings) -> dict[str, str] | None:
    """The bone map as a dict (None when it is empty: then a preset is guessed)."""
    rows = {row.joint: row.bone for row in settings.bone_map}
    return rows or None


classes = (MDD_PG_bone_pair, MDD_PG_segment, MDD_PG_settings, MDD_AddonPreferences)
