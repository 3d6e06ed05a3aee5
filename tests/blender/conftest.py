"""Fixtures for the add-on tests; bpy tests skip when the module is missing."""

from __future__ import annotations

import pytest


@pytest.fixture
def bpy_scene():
    """A factory-empty scene (20 fps is set by the keying)."""
    bpy = pytest.importorskip("bpy")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene
