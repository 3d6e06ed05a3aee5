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


def _core_on_path() -> None:
    """Make ``mdd_core`` importable: the project's own when this Python has it, else the numpy-only copy
    (``mdd_core.skeleton`` and the skeleton template) that ``build.py addon`` puts in ``vendor/``."""
    import importlib.util
    import os
    import sys

    vendor = os.path.join(os.path.dirname(os.path.abspath(__file__)), "vendor")
    if importlib.util.find_spec("mdd_core") is None and os.path.isdir(vendor) and vendor not in sys.path:
        sys.path.append(vendor)  # appended: a real mdd_core installed later still wins


def _classes() -> list[type]:
    _core_on_path()
    from . import bone_map_ops, operators, panel, properties

    return [*properties.classes, *operators.classes, *bone_map_ops.classes, *panel.classes]


def register() -> None:
    import bpy

    classes = _classes()  # puts mdd_core on the path first
    from .properties import MDD_PG_settings

    for cls in classes:
        bpy.utils.register_class(cls)
        _registered.append(cls)
    bpy.types.Scene.mdd = bpy.props.PointerProperty(type=MDD_PG_settings)


def unregister() -> None:
    import bpy

    from . import modal, worker_client

    run = modal.active()
    if run is not None:
        run.close()
    worker_client.close_workers()
    if hasattr(bpy.types.Scene, "mdd"):
        del bpy.types.Scene.mdd
    while _registered:
        bpy.utils.unregister_class(_registered.pop())
