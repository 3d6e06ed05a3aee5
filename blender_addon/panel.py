"""The sidebar panel (View3D > Sidebar > MDD): layout only, no computation."""

from __future__ import annotations

import bpy

from . import modal
from .keying import FPS, JOINTS_PROP, first_frame, shown_samples
from .operators import PREVIEW_IMAGE, shown_sample
from .properties import edit_range, timeline_segments

__all__ = ["MDD_UL_segments", "MDD_PT_main", "classes"]


class MDD_UL_segments(bpy.types.UIList):
    """The timeline's rows: prompt and seconds, editable in place."""

    bl_idname = "MDD_UL_segments"

    def draw_item(self, _context, layout, _data, item, _icon, _active_data, _active_prop, _index=0, _flt_flag=0):
        row = layout.row(align=True)
        row.prop(item, "prompt", text="", emboss=False)
        row.prop(item, "seconds", text="")


def _draw_timeline(layout: bpy.types.UILayout, s: bpy.types.PropertyGroup) -> None:
    row = layout.row()
    row.template_list("MDD_UL_segments", "", s, "segments", s, "segment_index", rows=3)
    col = row.column(align=True)
    col.operator("mdd.segment_add", text="", icon="ADD")
    col.operator("mdd.segment_remove", text="", icon="REMOVE")
    col.separator()
    col.operator("mdd.segment_move", text="", icon="TRIA_UP").direction = "UP"
    col.operator("mdd.segment_move", text="", icon="TRIA_DOWN").direction = "DOWN"
    frames = sum(f for _, f in timeline_segments(s))
    layout.label(text=f"{len(s.segments)} segment(s), {frames / FPS:g} s ({frames} frames)", icon="TIME")
    layout.prop(s, "overlap")


def _draw_preview(layout: bpy.types.UILayout) -> None:
    layout.separator()
    layout.operator("mdd.render_preview", icon="RENDER_STILL")
    img = bpy.data.images.get(PREVIEW_IMAGE)
    if img is not None:
        if img.preview is not None:  # made by the operator: draw() may not write to ID data
            layout.template_icon(icon_value=img.preview.icon_id, scale=8.0)
        else:
            layout.label(text=f"{img.size[0]} x {img.size[1]} px in the image {img.name!r}", icon="IMAGE_DATA")


def _draw_samples(layout: bpy.types.UILayout, obj: bpy.types.Object | None) -> None:
    """One button per sample of the shown batch (``mdd.activate_sample``); the others stay muted NLA tracks."""
    shown, samples = shown_samples(obj)
    if len(samples) < 2:
        return
    box = layout.box()
    box.label(text=f"Show sample ({len(samples)} of {shown.get('mdd_prompt', shown.name)!r})", icon="NLA")
    grid = box.grid_flow(row_major=True, columns=4, even_columns=True, align=True)
    for act in samples:
        op = grid.operator("mdd.activate_sample", text=str(act.get("mdd_sample", act.name)), depress=act == shown)
        op.action = act.name


def _draw_edit(layout: bpy.types.UILayout, context: bpy.types.Context) -> None:
    """The Edit box on the shown sample: Regenerate Range (the preview range, else the scene's) and Extend."""
    act = shown_sample(context)
    if act is None:
        return
    s = context.scene.mdd
    box = layout.box()
    box.label(text=f"Edit {act.name!r}", icon="GREASEPENCIL")
    if JOINTS_PROP not in act:
        box.label(text="Keyed without its joints: generate it again to edit it", icon="INFO")
        return
    box.prop(s, "edit_prompt", text="")
    start, end, which = edit_range(context.scene)
    first = first_frame(act)
    box.label(text=f"Frames {start}-{end} ({which}): {(start - first) / FPS:g}-{(end + 1 - first) / FPS:g} s",
              icon="PREVIEW_RANGE")  # fmt: skip
    box.operator("mdd.edit", text="Regenerate Range", icon="FILE_REFRESH").kind = "RANGE"
    row = box.row(align=True)
    row.prop(s, "extend_seconds")
    row.operator("mdd.edit", text="Extend", icon="FORWARD").kind = "EXTEND"


class MDD_PT_main(bpy.types.Panel):
    bl_label = "Text to Motion (MDD)"
    bl_idname = "MDD_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "MDD"

    def draw(self, context: bpy.types.Context) -> None:
        s = context.scene.mdd
        layout = self.layout
        layout.row(align=True).prop(s, "mode", expand=True)
        if s.mode == "TIMELINE":
            _draw_timeline(layout, s)
        else:
            layout.prop(s, "prompt", text="")
            row = layout.row(align=True)
            row.prop(s, "length_unit", expand=True)
            layout.prop(s, "length_seconds" if s.length_unit == "SECONDS" else "length_frames")
        col = layout.column(align=True)
        col.prop(s, "samples")
        col.prop(s, "use_model_defaults")
        sub = col.column(align=True)
        sub.enabled = not s.use_model_defaults
        sub.prop(s, "guidance_scale")
        sub.prop(s, "steps")
        col.prop(s, "seed")
        layout.prop(s, "target")
        if s.target is None:
            layout.label(text="A new SMPL-22 rig will be created", icon="ARMATURE_DATA")
        elif s.target.type == "ARMATURE" and "pelvis" not in s.target.data.bones:
            box = layout.box()
            row = box.row(align=True)
            row.prop(s, "preset", text="")
            row.operator("mdd.fill_bone_map", text="Fill")
            row.operator("mdd.load_bone_map", text="", icon="FILE_FOLDER")
            row.operator("mdd.save_bone_map", text="", icon="FILE_TICK")
            box.prop(s, "foot_lock")
            for item in s.bone_map:
                box.prop_search(item, "bone", s.target.data, "bones", text=item.joint)
        layout.prop(s, "in_place")
        layout.prop(s, "exact_joints")
        if s.target is not None:  # a new rig has no earlier samples to replace
            layout.row(align=True).prop(s, "regenerate", expand=True)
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
        _draw_samples(layout, s.target)
        _draw_edit(layout, context)
        layout.separator()
        col = layout.column(align=True)
        row = col.row(align=True)
        row.operator("mdd.create_rig", icon="ARMATURE_DATA")
        row.prop(s, "proxy_mesh", text="", icon="MESH_DATA")
        col.operator("mdd.import_joints", icon="IMPORT")
        col.operator("mdd.export_motion", icon="EXPORT")
        _draw_preview(layout)


classes = (MDD_UL_segments, MDD_PT_main)
