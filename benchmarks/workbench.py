"""The Workbench studio set the benchmarks' pictures share: engine, light, background, camera, floor (needs bpy)."""

from __future__ import annotations

import bpy
import numpy as np

from blender_addon.render import check_egl

__all__ = ["studio_scene", "ortho_camera", "look_at"]


def studio_scene(sc: bpy.types.Scene, panel: tuple[int, int]) -> None:
    """Workbench at ``panel`` (width, height) pixels, studio light with shadows and cavity, object colours,
    a light grey background; raises when no EGL display can render (``render.check_egl``)."""
    check_egl()
    sc.render.engine = "BLENDER_WORKBENCH"
    sc.render.resolution_x, sc.render.resolution_y = panel
    sc.render.resolution_percentage = 100
    sc.render.image_settings.file_format = "PNG"
    sc.render.image_settings.color_mode = "RGB"
    sc.view_settings.view_transform = "Standard"
    sh = sc.display.shading
    sh.light, sh.color_type, sh.show_shadows, sh.show_cavity = "STUDIO", "OBJECT", True, True
    sh.background_type, sh.background_color = "VIEWPORT", (0.95, 0.95, 0.95)
    sc.display.light_direction = (0.4, 0.3, 0.85)
    sc.world = bpy.data.worlds.new("bg")
    sc.world.color = (0.93, 0.93, 0.93)


def ortho_camera(sc: bpy.types.Scene, ortho_scale: float) -> bpy.types.Object:
    """An orthographic camera of ``ortho_scale`` metres across, made the scene's camera."""
    data = bpy.data.cameras.new("cam")
    data.type, data.ortho_scale, data.clip_end = "ORTHO", ortho_scale, 200.0
    cam = bpy.data.objects.new("cam", data)
    sc.collection.objects.link(cam)
    sc.camera = cam
    return cam


def look_at(cam: bpy.types.Object, target: np.ndarray, direction: np.ndarray, distance: float) -> None:
    """Put ``cam`` ``distance`` from ``target`` along ``direction``, looking at it, Z up."""
    from mathutils import Vector

    d = Vector(np.asarray(direction, dtype=float).tolist()).normalized()
    cam.location = Vector(np.asarray(target, dtype=float).tolist()) + d * distance
    cam.rotation_euler = (-d).to_track_quat("-Z", "Y").to_euler()
