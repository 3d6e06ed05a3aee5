"""Batch mode through the bpy module (no Blender executable exists here to test --python)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from addon_helpers import fixture_motion  # noqa: E402

from blender_addon import batch  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def test_batch_writes_blend_and_per_sample_exports(tmp_path):
    joints = fixture_motion("02_turn_in_place")
    np.save(tmp_path / "m.npy", np.stack([joints, joints[::-1]]).astype(np.float32))
    argv = ["--joints", str(tmp_path / "m.npy"), "--out", str(tmp_path / "s.blend"), "--export",
            str(tmp_path / "c.bvh"), "--name", "a turn"]  # fmt: skip
    assert batch.main(argv) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c_0.bvh", "c_1.bvh", "m.npy", "s.blend"]
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "s.blend"))
    assert sorted(a.name for a in bpy.data.actions) == ["a turn [0]", "a turn [1]"]
    texts = [(tmp_path / f"c_{k}.bvh").read_text() for k in range(2)]
    assert all(re.search(r"Frame Time:\s+0\.050000", t) for t in texts) and texts[0] != texts[1]


def test_batch_errors_exit_2_with_one_line(tmp_path, capsys):
    assert batch.main(["--joints", str(tmp_path / "none.npy"), "--out", str(tmp_path / "s.blend")]) == 2
    assert "none.npy" in capsys.readouterr().err
    np.save(tmp_path / "bad.npy", np.zeros((5, 21, 3)))
    assert batch.main(["--joints", str(tmp_path / "bad.npy"), "--export", str(tmp_path / "x.fbx")]) == 2
    assert "expected shape" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.npy"]


def test_script_args_after_double_dash():
    assert batch.script_args(["blender", "--background", "--python", "b.py", "--", "--joints", "x"]) == [
        "--joints", "x"]  # fmt: skip
    assert batch.script_args(["b.py", "--joints", "x"]) == ["--joints", "x"]


def test_batch_runs_as_a_module_in_a_fresh_process(tmp_path):
    np.save(tmp_path / "m.npy", fixture_motion("03_jump"))
    cmd = [sys.executable, "-m", "blender_addon.batch", "--joints", str(tmp_path / "m.npy"),
           "--export", str(tmp_path / "c.fbx")]  # fmt: skip
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "c.fbx").stat().st_size > 0


def test_batch_runs_as_a_script_with_blender_style_arguments(tmp_path):
    """What ``blender --background --python blender_addon/batch.py -- ...`` does, run by this Python."""
    np.save(tmp_path / "m.npy", fixture_motion("03_jump"))
    cmd = [sys.executable, str(ROOT / "blender_addon" / "batch.py"), "--background", "--", "--joints",
           str(tmp_path / "m.npy"), "--export", str(tmp_path / "c.usda")]  # fmt: skip
    out = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "c.usda").read_text().startswith("#usda")


PROMPT = "a person walks forward"


def _reference(model, samples):
    from mdd_core.pipeline import MDDPipeline

    pipe = MDDPipeline.from_pretrained(model)
    pipe.set_progress_bar_config(disable=True)
    return pipe(PROMPT, 40, samples=samples, scale=1.5, steps=2, seed=3).joints


def test_batch_generates_from_a_prompt_with_a_pipeline_folder(tmp_path, tiny_model):
    argv = ["--prompt", PROMPT, "--model", str(tiny_model), "--frames", "40", "--samples", "2", "--steps", "2",
            "--seed", "3", "--scale", "1.5", "--out", str(tmp_path / "s.blend"), "--save-joints",
            str(tmp_path / "j.npy"), "--export", str(tmp_path / "c.bvh")]  # fmt: skip
    assert batch.main(argv) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c_0.bvh", "c_1.bvh", "j.npy", "s.blend"]
    ref = _reference(tiny_model, samples=2)
    np.testing.assert_allclose(np.load(tmp_path / "j.npy"), ref, rtol=0, atol=1e-5)
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "s.blend"))
    assert sorted(a.name for a in bpy.data.actions) == [f"{PROMPT} [0]", f"{PROMPT} [1]"]
    assert bpy.data.actions[0]["mdd_prompt"] == PROMPT


def test_batch_generates_through_a_worker_python(tmp_path, tiny_model, monkeypatch):
    """What the Blender binary (no torch) does: --worker-python runs the model out of process."""
    from blender_addon import worker_client

    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    argv = ["--prompt", PROMPT, "--model", str(tiny_model), "--length", "2.1", "--steps", "2", "--seed", "3",
            "--scale", "1.5", "--worker-python", sys.executable, "--save-joints", str(tmp_path / "j.npy")]  # fmt: skip
    try:
        assert batch.main(argv) == 0
    finally:
        worker_client.close_workers()
    ref = _reference(tiny_model, samples=1)
    np.testing.assert_allclose(np.load(tmp_path / "j.npy"), ref, rtol=0, atol=1e-5)


def test_batch_generation_errors(tmp_path, tiny_model, capsys):
    assert batch.main(["--prompt", PROMPT, "--length", "700", "--out", str(tmp_path / "s.blend")]) == 2
    assert "--seconds must be 2..600 seconds" in capsys.readouterr().err
    assert batch.main(["--prompt", PROMPT, "--frames", "42", "--out", str(tmp_path / "s.blend")]) == 2
    assert "--frames must be 40..12000 frames and a multiple of 4" in capsys.readouterr().err
    np.save(tmp_path / "m.npy", fixture_motion("03_jump"))
    assert batch.main(["--joints", str(tmp_path / "m.npy"), "--steps", "3", "--out", str(tmp_path / "s.blend")]) == 2
    assert "--steps: only for --prompt" in capsys.readouterr().err
    assert batch.main(["--prompt", PROMPT, "--model", str(tmp_path), "--out", str(tmp_path / "s.blend")]) == 2
    assert "model_index.json missing" in capsys.readouterr().err
    assert batch.main(["--prompt", PROMPT, "--model", str(tiny_model), "--out", str(tmp_path / "s.txt")]) == 2
    assert "--out" in capsys.readouterr().err and sorted(p.name for p in tmp_path.iterdir()) == ["m.npy"]
