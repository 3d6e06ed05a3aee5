"""Generation inside Blender with a tiny saved pipeline: the blocking operator (background mode), the modal
state machine driven with Blender's event sequence through a real worker process, cancel and failures.

Blender cannot run modal operators headless (``INVOKE_DEFAULT`` calls ``execute()`` in background mode,
BLENDER.md §10), so ``modal.ModalGeneration`` -- everything ``modal()`` does -- is driven directly.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("one_thread_workers")]

from addon_helpers import Recorder, drive_modal, fixture_motion, scene_snapshot, unmappable_target  # noqa: E402

from blender_addon import generate, modal  # noqa: E402
from blender_addon.keying import key_motion  # noqa: E402
from blender_addon.operators import key_generated  # noqa: E402
from blender_addon.rig import build_rig  # noqa: E402
from mdd_core.errors import GenerationCancelled  # noqa: E402

ROOT = str(Path(__file__).resolve().parents[2])
PROMPT = "a person walks forward"


@pytest.fixture
def addon(bpy_scene, tiny_model, monkeypatch):
    """The add-on enabled the legacy way (so it has preferences), its model folder set to the tiny pipeline.

    Disabling it shuts its workers down; here they live on to the module's end (one worker start per module).
    """
    import addon_utils

    from blender_addon import worker_client

    monkeypatch.setattr(worker_client, "close_workers", lambda: None)

    if ROOT not in sys.path:
        sys.path.append(ROOT)
    addon_utils.enable("blender_addon", default_set=True, handle_error=lambda e: (_ for _ in ()).throw(e))
    prefs = bpy.context.preferences.addons["blender_addon"].preferences
    prefs.model_dir = str(tiny_model)
    s = bpy_scene.mdd
    s.prompt, s.length_unit, s.length_frames, s.samples, s.steps, s.seed, s.guidance_scale = (
        PROMPT, "FRAMES", 40, 2, 3, 5, 1.5)  # fmt: skip
    s.use_model_defaults = False
    yield bpy_scene
    addon_utils.disable("blender_addon", default_set=True)


def _request():
    return generate.GenerationRequest(((PROMPT, 40),), samples=2, scale=1.5, steps=3, seed=5)


def _reference(tiny_model):
    return generate.find_generate_fn(str(tiny_model), "CPU", in_process=True)(_request(), None).joints


def _animated_target(scene):
    """An SMPL-22 rig that already has an action (to check it is left exactly as it was)."""
    obj = build_rig(scene, name="Actor")
    key_motion(obj, fixture_motion("01_walk_turn")[:40], name="old walk", scene=scene)
    scene.mdd.target = obj
    return obj


def _run(job, rec: Recorder, *, events=(), timeout: float = 60.0):
    done = lambda context, joints: key_generated(context, _request(), joints)  # noqa: E731
    return drive_modal(job, done, rec, events=events, timeout=timeout)


def test_execute_runs_blocking_in_process_and_keys_one_action_per_sample(addon, tiny_model):
    assert bpy.ops.mdd.generate("INVOKE_DEFAULT") == {"FINISHED"}  # background: invoke() -> execute()
    obj = addon.mdd.target
    assert obj.name == "SMPL22" and sorted(a.name for a in bpy.data.actions) == [f"{PROMPT} [0]", f"{PROMPT} [1]"]
    tracks = obj.animation_data.nla_tracks
    assert len(tracks) == 2 and [t.mute for t in tracks] == [False, True]
    assert obj.animation_data.action.name == f"{PROMPT} [0]" and bpy.data.actions[0]["mdd_seed"] == 5


def test_modal_generation_through_the_worker_keys_the_workers_joints(addon, tiny_model):
    rec = Recorder()
    before = len(bpy.data.actions)
    job = generate.start_job(_request(), str(tiny_model), "CPU")
    assert modal.active() is None
    answers = _run(job, rec)
    assert answers[-1] == {"FINISHED"} and set(map(frozenset, answers[:-1])) <= {frozenset({"PASS_THROUGH"})}
    np.testing.assert_allclose(job.joints, _reference(tiny_model), rtol=0, atol=1e-5)
    assert len(bpy.data.actions) == before + 2 and addon.mdd.target.name == "SMPL22"
    fractions = [f for f, _ in rec.updates]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert any("starting the worker" in t or "loading the model" in t for _, t in rec.updates)
    assert rec.reports == [("INFO", f"2 sample(s) keyed on SMPL22: {PROMPT} [0], {PROMPT} [1]")]


def test_escape_cancels_and_leaves_the_scene_exactly_as_it_was(addon, tiny_model):
    _animated_target(addon)
    addon.mdd.regenerate = "REPLACE"  # the earlier samples go only once new ones are keyed
    before = scene_snapshot(addon)
    rec = Recorder()
    job = generate.start_job(_request(), str(tiny_model), "CPU")
    answers = _run(job, rec, events=["MOUSEMOVE", "ESC"])
    assert answers[:2] == [{"PASS_THROUGH"}, {"RUNNING_MODAL"}] and answers[-1] == {"CANCELLED"}
    assert job.state == "cancelled" and job.joints is None
    assert rec.reports == [("WARNING", "Generation cancelled; the scene is unchanged")]
    assert scene_snapshot(addon) == before
    job = generate.start_job(_request(), str(tiny_model), "CPU")  # the same worker serves the next request
    assert _run(job, Recorder())[-1] == {"FINISHED"}
    assert [t.name for t in addon.mdd.target.animation_data.nla_tracks] == [f"{PROMPT} [0]", f"{PROMPT} [1]"]


def test_failures_report_one_error_and_leave_the_scene_exactly_as_it_was(addon, tiny_model, tmp_path):
    _animated_target(addon)
    addon.mdd.regenerate = "REPLACE"
    before = scene_snapshot(addon)
    rec = Recorder()
    answers = _run(generate.start_job(_request(), str(tmp_path / "no_model"), "CPU"), rec)  # the worker's error
    assert answers[-1] == {"CANCELLED"} and rec.reports[0][0] == "ERROR"
    assert "no_model/model_index.json: not a pipeline folder" in rec.reports[0][1]
    assert scene_snapshot(addon) == before
    unmappable_target(addon)  # keying fails after generation
    before = scene_snapshot(addon)
    rec = Recorder()
    assert _run(generate.start_job(_request(), str(tiny_model), "CPU"), rec)[-1] == {"CANCELLED"}
    assert rec.reports[0][0] == "ERROR" and scene_snapshot(addon) == before


def test_a_bad_worker_python_is_an_error_even_when_the_model_runs_here(addon, tmp_path):
    """The user chose a Worker Python: a wrong path is said in one line on both paths (blocking, where the model
    could run in this process, and the panel's worker job), not silently replaced by this Python."""
    bpy.context.preferences.addons["blender_addon"].preferences.worker_python = str(tmp_path / "no_python")
    _animated_target(addon)
    before = scene_snapshot(addon)
    with pytest.raises(RuntimeError, match=r"^Error: Worker Python '.*no_python': no such file; set it in"):
        bpy.ops.mdd.generate()
    with pytest.raises(generate.ModelUnavailableError, match=r"Worker Python '.*no_python': no such file"):
        generate.start_job(_request(), "", "CPU", str(tmp_path / "no_python"))
    assert scene_snapshot(addon) == before


def test_blender_progress_drives_the_window_managers_calls_headless(addon):
    """Timer, progress bar and status text: the same calls as in the UI (no-ops in background mode)."""
    progress = modal.BlenderProgress(bpy.context)
    assert progress.timer is not None and progress.workspace is not None
    progress.update(0.5, "MDD: generating, step 5/10 (Esc to cancel)")
    progress.end()
    assert progress.timer is None


def test_one_generation_at_a_time_and_the_cancel_button(addon, tiny_model):
    rec = Recorder()
    job = generate.start_job(_request(), str(tiny_model), "CPU")
    run = modal.ModalGeneration(job, lambda c, j: "", report=rec.report, progress=rec)
    try:
        assert not bpy.ops.mdd.generate.poll() and bpy.ops.mdd.cancel_generate.poll()
        with pytest.raises(RuntimeError, match="already running"):
            modal.ModalGeneration(job, lambda c, j: "", report=rec.report)
        assert bpy.ops.mdd.cancel_generate() == {"FINISHED"} and job.cancel_requested
    finally:
        run.close()
    assert modal.active() is None and bpy.ops.mdd.generate.poll() and not bpy.ops.mdd.cancel_generate.poll()
    job.poll(5.0)


def test_blocking_worker_path_progress_and_cancel(tiny_model):
    fn = generate.find_generate_fn(str(tiny_model), "CPU", in_process=False)
    steps = []
    joints = fn(_request(), lambda step, total: steps.append((step, total))).joints
    np.testing.assert_allclose(joints, _reference(tiny_model), rtol=0, atol=1e-5)
    assert steps[-1] == (3, 3)
    with pytest.raises(GenerationCancelled):
        fn(dataclasses.replace(_request(), steps=10), lambda step, total: False)
    with pytest.raises(generate.ModelUnavailableError, match="Worker Python '/no/python': no such file"):
        generate.start_job(_request(), str(tiny_model), "CPU", "/no/python")
    with pytest.raises(generate.ModelUnavailableError, match="model_index.json missing"):
        generate.find_generate_fn(str(tiny_model.parent), "CPU", in_process=True)
    import torch

    if not torch.cuda.is_available():
        with pytest.raises(generate.ModelUnavailableError, match="device 'cuda': .* sees no CUDA GPU"):
            generate.find_generate_fn(str(tiny_model), "GPU", in_process=True)


def test_a_worker_dying_mid_request_fails_cleanly(addon, tiny_model):
    """Last in the module: it kills the shared worker."""
    _animated_target(addon)
    before = scene_snapshot(addon)
    job = generate.start_job(_request(), str(tiny_model), "CPU")
    job.client.kill()
    rec = Recorder()
    assert _run(job, rec)[-1] == {"CANCELLED"} and "exited with code -9" in rec.reports[0][1]
    assert scene_snapshot(addon) == before
