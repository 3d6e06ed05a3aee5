"""MDD text-to-motion for Blender: registration only.

Submodules are imported in ``register()`` so that the bpy-free parts (``posemath``)
import without Blender. Order: properties -> operators -> panels, then
``Scene.mdd``; ``unregister()`` is the exact reverse.
"""

bl_info = {
    "name": "MDD Text to Motion",
    "author": "mdd-motion contributors",
    "version": (0, 1, 0),
    "blender": (4, 2, 0),
    "location": "View3D > Sidebar > MDD",
    "description": "Generate SMPL-22 motions from text (DiverseMotion / MDD), key them on an armature, export them",
    "category": "Animation",
}

_registered: list[type] = []


def _classes() -> list[type]:
    from . import operators, panel, properties

    return [*properties.classes, *operators.classes, *panel.classes]


def register() -> None:
    import bpy

    from .properties import MDD_PG_settings

    for cls in _classes():
        bpy.utils.register_class(cls)
        _registered.append(cls)
    bpy.types.Scene.mdd = bpy.props.PointerProperty(type=MDD_PG_settings)


def unregister() -> None:
    import bpy

    if hasattr(bpy.types.Scene, "mdd"):
        del bpy.types.Scene.mdd
    while _registered:
        bpy.utils.unregister_class(_registered.pop())
