"""The sidebar panel (View3D > Sidebar > MDD): layout only, no computation."""

from __future__ import annotations

import bpy

from . import modal

__all__ = ["MDD_PT_main", "classes"]


class MDD_PT_main(bpy.types.Panel):
    bl_label = "Text to Motion (MDD)"
    bl_idname = "MDD_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "MDD"

    def draw(self, context: bpy.types.Context) -> None:
        s = context.scene.mdd
        layout = self.layout
        layout.prop(s, "prompt", text="")
        row = layout.row(align=True)
        row.prop(s, "length_unit", expand=True)
        layout.prop(s, "length_seconds" if s.length_unit == "SECONDS" else "length_frames")
        col = layout.column(align=True)
        col.prop(s, "samples")
        col.prop(s, "guidance_scale")
        col.prop(s, "steps")
        col.prop(s, "seed")
        layout.prop(s, "target")
        if s.target is None:
            layout.label(text="A new SMPL-22 rig will be created", icon="ARMATURE_DATA")
        elif s.target.type == "ARMATURE" and "pelvis" not in s.target.data.bones:
            box = layout.box()
            row = box.row(align=True)
            row.prop(s, "preset", text="")
            row.operator("mdd.fill_bone_map", text="Fill")
            box.prop(s, "foot_lock")
            for item in s.bone_map:
                box.prop_search(item, "bone", s.target.data, "bones", text=item.joint)
        layout.prop(s, "in_place")
        run = modal.active()
        if run is None:
            layout.operator("mdd.generate", icon="PLAY")
        else:
            row = layout.row(align=True)
            if hasattr(row, "progress"):  # UILayout.progress: Blender 4.0+
                row.progress(factor=run.job.progress, type="BAR", text=run.job.status_text.removeprefix("MDD: "))
            else:
                row.label(text=run.job.status_text)
            row.operator("mdd.cancel_generate", text="", icon="CANCEL")
        layout.separator()
        col = layout.column(align=True)
        col.operator("mdd.create_rig", icon="ARMATURE_DATA")
        col.operator("mdd.import_joints", icon="IMPORT")
        col.operator("mdd.export_motion", icon="EXPORT")


classes = (MDD_PT_main,)
