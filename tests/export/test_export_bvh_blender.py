"""Blender's own BVH importer reads the file back to the input joints (skips without bpy)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mdd_core.export.bvh import write_bvh
from mdd_core.skeleton import SMPL22_JOINT_NAMES

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "humanml3d_repr"


@pytest.mark.blender
@pytest.mark.parametrize("order", ["ZYX", "YXZ"])
def test_blender_import_reproduces_the_joints(tmp_path: Path, order: str) -> None:
    bpy = pytest.importorskip("bpy")
    joints = np.load(FIXTURES / "01_walk_turn.npz")["global_positions"][::4]
    path = write_bvh(tmp_path / "walk.bvh", joints, rotation_order=order).path
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(path), global_scale=0.01, use_fps_scale=False, update_scene_fps=True)
    obj = bpy.context.object
    scene = bpy.context.scene
    assert obj.type == "ARMATURE" and scene.render.fps == 20
    back = np.zeros_like(joints, dtype=np.float64)
    for f in range(len(joints)):
        scene.frame_set(scene.frame_start + f)
        for j, name in enumerate(SMPL22_JOINT_NAMES):
            head = obj.matrix_world @ obj.pose.bones[name].head
            back[f, j] = (head.x, head.z, -head.y)  # Blender Z up, -Y forward -> Y up, +Z forward
    assert np.abs(back - joints).max() < 1e-3
