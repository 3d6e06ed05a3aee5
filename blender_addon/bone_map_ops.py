"""Operators for the panel's bone map: fill it from the target's bones, save it to a file, load it back."""

from __future__ import annotations

import bpy
from bpy.props import StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from . import bone_names
from . import posemath as pm
from .properties import bone_mapping
from .retarget import guess_mapping
from .sparse_rig import OPTIONAL_JOINTS

__all__ = ["MDD_OT_fill_bone_map", "MDD_OT_save_bone_map", "MDD_OT_load_bone_map", "classes"]


def _target_armature(context: bpy.types.Context) -> bool:
    t = context.scene.mdd.target
    return t is not None and t.type == "ARMATURE"


def _set_rows(settings: bpy.types.PropertyGroup, mapping: dict[str, str]) -> None:
    settings.bone_map.clear()
    for joint in pm.JOINT_NAMES:
        row = settings.bone_map.add()
        row.joint, row.bone = joint, mapping.get(joint, "")


def _coverage(source: str, mapping: dict[str, str]) -> tuple[set[str], str]:
    """(report level, message) saying what ``mapping`` leaves out: required joints, or only those ``sparse_rig``
    completes (spine joints from the rig's spine chain; other spine joints, collars and toes virtual)."""
    missing = [j for j in pm.JOINT_NAMES if not mapping.get(j)]
    required = [j for j in missing if j not in OPTIONAL_JOINTS]
    if required:
        return {"WARNING"}, f"{source}: no bone found for {', '.join(required)}; fill them in"
    if missing:
        return {"INFO"}, (f"{source}: {22 - len(missing)} of 22 joints mapped; {', '.join(missing)}: taken from the "
                          "rig's spine chain, else virtual joints (no bone to key)")  # fmt: skip
    return {"INFO"}, f"{source}: all 22 joints mapped"


class MDD_OT_fill_bone_map(bpy.types.Operator):
    """Fill the bone map from the target's bones (the chosen preset, or Auto: presets, then names and hierarchy);
    correct the rows afterwards"""

    bl_idname = "mdd.fill_bone_map"
    bl_label = "Fill Bone Map"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _target_armature(context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        s = context.scene.mdd
        preset, found = guess_mapping(s.target, s.preset)
        _set_rows(s, found)
        self.report(*_coverage(preset, found))
        return {"FINISHED"}


class MDD_OT_save_bone_map(bpy.types.Operator, ExportHelper):
    """Save the bone map (or, when it is empty, the one Auto finds) as a JSON mapping file"""

    bl_idname = "mdd.save_bone_map"
    bl_label = "Save Bone Map"

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _target_armature(context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        s = context.scene.mdd
        mapping, preset = bone_mapping(s), "CUSTOM"
        if mapping is None:
            preset, mapping = guess_mapping(s.target, s.preset)
        try:
            bone_names.write_mapping_file(self.filepath, mapping, armature=s.target.name, preset=preset)
        except OSError as err:
            self.report({"ERROR"}, f"{self.filepath}: cannot write ({err.strerror or err})")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Bone map of {s.target.name!r} ({len(mapping)} joints) saved to {self.filepath}")
        return {"FINISHED"}


class MDD_OT_load_bone_map(bpy.types.Operator, ImportHelper):
    """Load a bone map from a mapping file (JSON, or lines 'SMPL_joint bone'); the bones must be in the target"""

    bl_idname = "mdd.load_bone_map"
    bl_label = "Load Bone Map"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: StringProperty(default="*.json;*.txt", options={"HIDDEN"})

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _target_armature(context)

    def execute(self, context: bpy.types.Context) -> set[str]:
        s = context.scene.mdd
        try:
            mapping = bone_names.read_mapping_file(self.filepath)
        except ValueError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        absent = [b for b in mapping.values() if b not in s.target.data.bones]
        if absent:  # the rows stay as they were
            self.report({"ERROR"}, f"{self.filepath}: {s.target.name!r} has no bone {', '.join(map(repr, absent))}")
            return {"CANCELLED"}
        _set_rows(s, mapping)
        self.report(*_coverage(bpy.path.basename(self.filepath), mapping))
        return {"FINISHED"}


classes = (MDD_OT_fill_bone_map, MDD_OT_save_bone_map, MDD_OT_load_bone_map)
