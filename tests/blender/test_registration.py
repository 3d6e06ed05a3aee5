"""Registration: properties -> operators -> panels, Scene.mdd, exact reverse, no leaks."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

NAMES = (
    "MDD_PG_bone_pair", "MDD_PG_settings", "MDD_AddonPreferences", "MDD_OT_generate", "MDD_OT_edit",
    "MDD_OT_cancel_generate", "MDD_OT_create_rig", "MDD_OT_import_joints", "MDD_OT_export_motion",
    "MDD_OT_activate_sample", "MDD_OT_fill_bone_map", "MDD_OT_save_bone_map", "MDD_OT_load_bone_map",
    "MDD_PT_main", "MDD_PG_segment", "MDD_UL_segments",
    "MDD_OT_segment_add", "MDD_OT_segment_remove", "MDD_OT_segment_move", "MDD_OT_render_preview",
)  # fmt: skip


def _registered() -> set[str]:
    from blender_addon import _classes

    return {cls.__name__ for cls in _classes() if cls.is_registered} | {n for n in NAMES if hasattr(bpy.types, n)}


def test_register_unregister_register_leaves_nothing_behind(bpy_scene):
    import blender_addon

    assert _registered() == set()
    for _ in range(2):
        blender_addon.register()
        assert _registered() == set(NAMES)
        assert bpy.context.scene.mdd.samples == 3
        blender_addon.unregister()
        assert _registered() == set() and not hasattr(bpy.types.Scene, "mdd")
        assert blender_addon._registered == []


def test_enable_as_legacy_addon_with_preferences(bpy_scene):
    import addon_utils

    root = str(Path(__file__).resolve().parents[2])
    if root not in sys.path:
        sys.path.append(root)
    try:
        addon_utils.enable("blender_addon", default_set=True, handle_error=lambda e: (_ for _ in ()).throw(e))
        assert addon_utils.check("blender_addon") == (True, True)
        prefs = bpy.context.preferences.addons["blender_addon"].preferences
        assert prefs.device == "CPU" and prefs.model_dir == ""
        assert hasattr(bpy.ops.mdd, "generate") and _registered() == set(NAMES)
    finally:
        addon_utils.disable("blender_addon", default_set=True)
    assert _registered() == set() and "blender_addon" not in bpy.context.preferences.addons


class _Recorder:
    """A layout that records labels (the preferences' draw)."""

    def __init__(self) -> None:
        self.labels: list[tuple[str, str]] = []

    def label(self, text: str = "", icon: str = "NONE") -> None:
        self.labels.append((text, icon))

    def __getattr__(self, _name):  # column(), prop(): the same recorder / nothing
        return lambda *a, **k: self


def test_preferences_say_in_one_line_whether_the_worker_python_can_run_the_model(monkeypatch, tmp_path):
    from blender_addon import python_check
    from blender_addon.properties import MDD_AddonPreferences

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).resolve().parents[2]))  # this checkout's mdd_core
    monkeypatch.setattr(python_check, "_CACHE", {})
    for python, line, icon in ((str(tmp_path / "no_python"), ": no such file", "ERROR"),
                               (sys.executable, "Ready: Worker Python", "CHECKMARK")):
        prefs = type("Prefs", (), {"layout": _Recorder(), "worker_python": python, "model_dir": ""})()
        MDD_AddonPreferences.draw(prefs, bpy.context)
        [(text, shown_icon)] = prefs.layout.labels
        assert line in text and shown_icon == icon and "\n" not in text, text
