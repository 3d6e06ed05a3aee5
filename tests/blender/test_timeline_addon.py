"""Timelines in the add-on with a tiny saved pipeline: the segment list and its operators, the blocking operator
(background mode), the modal state machine through a real worker process, markers at segment starts, and cancel
and failures that leave the scene (markers included) exactly as it was.

As in ``test_generate_modal.py``, ``modal.ModalGeneration`` is driven with Blender's event sequence, since
Blender cannot run modal operators headless.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("one_thread_workers")]

from addon_helpers import (  # noqa: E402
    Recorder,
    drive_modal,
    evaluated_joints,
    fixture_motion,
    markers,
    scene_snapshot,
    unmappable_target,
)

from blender_addon import generate, panel  # noqa: E402
from blender_addon.keying import key_motion  # noqa: E402
from blender_addon.operators import key_generated, settings_request  # noqa: E402
from blender_addon.properties import segment_frames, timeline_segments  # noqa: E402
from blender_addon.rig import build_rig  # noqa: E402
from blender_addon.worker_client import GenerationJob  # noqa: E402
from mdd_core.errors import GenerationCancelled  # noqa: E402

ROOT = str(Path(__file__).resolve().parents[2])
SEGMENTS = (("a person walks forward", 2.4), ("a person jumps", 2.0))  # 48 + 40 frames: one window each
STARTS, TOTAL = [0, 48], 88
NAME = "a person walks forward > a person jumps"


@pytest.fixture
def addon(bpy_scene, tiny_model, monkeypatch):
    """The add-on enabled (legacy way), its model folder the tiny pipeline, the panel in timeline mode."""
    import addon_utils

    from blender_addon import worker_client

    monkeypatch.setattr(worker_client, "close_workers", lambda: None)  # one worker for the module
    if ROOT not in sys.path:
        sys.path.append(ROOT)
    addon_utils.enable("blender_addon", default_set=True, handle_error=lambda e: (_ for _ in ()).throw(e))
    bpy.context.preferences.addons["blender_addon"].preferences.model_dir = str(tiny_model)
    s = bpy_scene.mdd
    s.mode, s.samples, s.steps, s.seed, s.guidance_scale, s.overlap = "TIMELINE", 2, 2, 5, 1.5, 2
    s.use_model_defaults = False
    for prompt, seconds in SEGMENTS:
        row = s.segments.add()
        row.prompt, row.seconds = prompt, seconds
    yield bpy_scene
    addon_utils.disable("blender_addon", default_set=True)


def _request() -> generate.GenerationRequest:
    return generate.GenerationRequest(((SEGMENTS[0][0], 48), (SEGMENTS[1][0], 40)), samples=2, scale=1.5, steps=2,
                                    seed=5, overlap=2)  # fmt: skip


def _reference(tiny_model) -> np.ndarray:
    return generate.find_generate_fn(str(tiny_model), "CPU", in_process=True)(_request(), None).joints


def _user_scene(scene):
    """An animated SMPL-22 rig as the target, and markers of the user's own (two at frames the timeline uses)."""
    obj = build_rig(scene, name="Actor")
    key_motion(obj, fixture_motion("01_walk_turn")[:40], name="old walk", scene=scene)
    scene.mdd.target = obj
    scene.timeline_markers.new("user", frame=10)
    scene.timeline_markers.new("a person jumps", frame=49).select = True  # same name and frame: not doubled
    scene.timeline_markers.new("F_01", frame=1)
    return obj


def _run(job, rec: Recorder, *, events=(), timeout: float = 60.0):
    done = lambda context, joints: key_generated(context, _request(), joints)  # noqa: E731
    return drive_modal(job, done, rec, events=events, timeout=timeout)


# ---------------------------------------------------------------------------------------------------------------
# The segment list


def test_single_prompt_mode_is_the_default_and_segments_round_to_tokens(bpy_scene):
    import blender_addon

    blender_addon.register()
    try:
        s = bpy_scene.mdd
        assert s.mode == "PROMPT" and len(s.segments) == 0 and s.overlap == 4
        assert len(settings_request(bpy.context).segments) == 1 and settings_request(bpy.context).markers == []
        row = s.segments.add()
        row.seconds = 1.0  # clamped to the model's minimum by the property
        assert row.seconds == pytest.approx(2.0)
        assert [segment_frames(x) for x in (2.0, 2.3, 2.5, 3.0, 9.9, 30.0)] == [40, 48, 48, 60, 200, 600]
        s.mode = "TIMELINE"
        assert settings_request(bpy.context).segments == ((row.prompt, 40),)
    finally:
        blender_addon.unregister()


def test_segment_operators_add_remove_and_move(addon):
    s = addon.mdd
    s.segments.clear()
    assert not bpy.ops.mdd.generate.poll()  # timeline mode with no segment
    assert not bpy.ops.mdd.segment_remove.poll() and not bpy.ops.mdd.segment_move.poll()
    s.prompt = "a person waves"
    assert bpy.ops.mdd.segment_add() == {"FINISHED"}  # the first takes the single prompt
    assert [(r.prompt, r.seconds) for r in s.segments] == [("a person waves", 4.0)] and s.segment_index == 0
    assert bpy.ops.mdd.generate.poll()
    s.segments[0].seconds = 3.0
    bpy.ops.mdd.segment_add()  # a copy after the selected one, selected
    s.segments[1].prompt = "a person sits down"
    s.segment_index = 0
    bpy.ops.mdd.segment_add()
    s.segments[1].prompt = "a person jumps"
    assert [r.prompt for r in s.segments] == ["a person waves", "a person jumps", "a person sits down"]
    assert s.segment_index == 1 and s.segments[1].seconds == 3.0
    assert bpy.ops.mdd.segment_move(direction="DOWN") == {"FINISHED"} and s.segment_index == 2
    assert bpy.ops.mdd.segment_move(direction="DOWN") == {"CANCELLED"}  # already last
    assert [r.prompt for r in s.segments] == ["a person waves", "a person sits down", "a person jumps"]
    s.segment_index = 1
    assert bpy.ops.mdd.segment_move(direction="UP") == {"FINISHED"} and s.segment_index == 0
    assert [r.prompt for r in s.segments] == ["a person sits down", "a person waves", "a person jumps"]
    s.segment_index = 2
    assert bpy.ops.mdd.segment_remove() == {"FINISHED"} and s.segment_index == 1
    assert [r.prompt for r in s.segments] == ["a person sits down", "a person waves"]
    assert timeline_segments(s) == (("a person sits down", 60), ("a person waves", 60))
    request = settings_request(bpy.context)
    assert request.frames == 120 and request.starts == [0, 60] and request.overlap == 2
    assert request.seconds() == [("a person sits down", 3.0), ("a person waves", 3.0)]


def test_timeline_request_checks_name_the_segment():
    with pytest.raises(ValueError, match="add at least one"):
        generate.GenerationRequest(()).check()
    with pytest.raises(ValueError, match=r"segment 2 \(' '\): the prompt is empty"):
        generate.GenerationRequest((("a person walks", 40), (" ", 40))).check()
    with pytest.raises(ValueError, match=r"segment 1 \('a person walks'\): 42 frames; expected a whole number >= 40"):
        generate.GenerationRequest((("a person walks", 42),)).check()
    with pytest.raises(ValueError, match="segments: 620 s in all; at most 600 s"):
        generate.GenerationRequest((("a person walks", 400),) * 31).check()
    with pytest.raises(ValueError, match="samples must be a whole number 1..64, got 0"):
        generate.GenerationRequest((("a person walks", 40),), samples=0).check()
    with pytest.raises(ValueError, match="overlap must be a whole number of tokens 0..39, got 40"):
        generate.GenerationRequest((("a person walks", 40),), overlap=40).check()


class _Layout:
    """Records a panel's ``draw``; checks every property it shows exists."""

    def __init__(self, shown: list[str]) -> None:
        self.shown = shown

    def prop(self, data, name, **_kw):
        assert name in data.bl_rna.properties, name
        self.shown.append(name)

    def template_list(self, list_type, _id, data, name, active_data, active_name, **_kw):
        assert list_type in {c.bl_idname for c in panel.classes if hasattr(c, "draw_item")}
        assert name in data.bl_rna.properties and active_name in active_data.bl_rna.properties
        self.shown.append(name)

    def operator(self, idname, **_kw):
        category, name = idname.split(".")
        assert hasattr(getattr(bpy.ops, category), name), idname
        return type("Props", (), {})()

    def label(self, **kw):
        self.shown.append(kw.get("text", ""))

    def __getattr__(self, _name):  # row(), column(), box(), separator(), progress(): the same recorder
        return lambda *a, **k: self


def test_panel_draws_the_segment_list_in_timeline_mode_only(addon):
    for mode, wanted, absent in (("TIMELINE", "segments", "prompt"), ("PROMPT", "prompt", "segments")):
        addon.mdd.mode = mode
        shown: list[str] = []
        panel.MDD_PT_main.draw(type("Panel", (), {"layout": _Layout(shown)})(), bpy.context)
        assert wanted in shown and absent not in shown and "mode" in shown
    shown = []
    addon.mdd.mode = "TIMELINE"
    panel.MDD_PT_main.draw(type("Panel", (), {"layout": _Layout(shown)})(), bpy.context)
    assert "2 segment(s), 4.4 s (88 frames)" in shown and "overlap" in shown


# ---------------------------------------------------------------------------------------------------------------
# Generation


def test_execute_keys_one_action_per_sample_over_the_whole_timeline_withmarkers(addon, tiny_model):
    addon.timeline_markers.new("user", frame=10)
    assert bpy.ops.mdd.generate("INVOKE_DEFAULT") == {"FINISHED"}  # background: invoke() -> execute()
    obj = addon.mdd.target
    assert obj.name == "SMPL22" and sorted(a.name for a in bpy.data.actions) == [f"{NAME} [0]", f"{NAME} [1]"]
    for act in bpy.data.actions:
        assert tuple(act.frame_range) == (1.0, float(TOTAL))
        assert list(act["mdd_segment_prompts"]) == [p for p, _ in SEGMENTS] and act["mdd_prompt"] == NAME
        assert list(act["mdd_segment_starts"]) == STARTS and list(act["mdd_segment_frames"]) == [48, 40]
    assert (addon.frame_start, addon.frame_end) == (1, TOTAL)
    assert [t.mute for t in obj.animation_data.nla_tracks] == [False, True]
    assert [m[:2] for m in markers(addon)] == [("a person jumps", 49), ("a person walks forward", 1), ("user", 10)]
    ref = _reference(tiny_model)
    frames = [1, 47, 48, 49, 50, TOTAL]  # across the seam
    got = evaluated_joints(obj, frames)
    assert np.abs(got - ref[0, [f - 1 for f in frames]]).max() < 1e-3


def test_modal_timeline_through_the_worker(addon, tiny_model):
    _user_scene(addon)
    addon.mdd.target = None  # a new rig
    before = markers(addon)
    rec = Recorder()
    job = generate.start_job(_request(), str(tiny_model), "CPU")
    assert isinstance(job, GenerationJob)
    answers = _run(job, rec)
    assert answers[-1] == {"FINISHED"}
    np.testing.assert_allclose(job.joints, _reference(tiny_model), rtol=0, atol=1e-5)
    assert job.segment_starts == STARTS and job.segment_ends == [48, TOTAL] and job.seam_frames == [48]
    assert job.prompts == [p for p, _ in SEGMENTS] and job.total == 4  # two windows of two steps
    fractions = [f for f, _ in rec.updates]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert rec.reports == [("INFO", f"2 sample(s) keyed on SMPL22: {NAME} [0], {NAME} [1]; 2 segment(s), "
                                    "88 frames, markers at frames 1, 49")]  # fmt: skip
    assert markers(addon) == sorted(before + [("a person walks forward", 1, True)])  # 'a person jumps' was at 49


def test_blocking_worker_path_and_its_cancel(tiny_model):
    fn = generate.find_generate_fn(str(tiny_model), "CPU", in_process=False)
    steps = []
    joints = fn(_request(), lambda step, total: steps.append((step, total))).joints
    np.testing.assert_allclose(joints, _reference(tiny_model), rtol=0, atol=1e-5)
    assert steps[-1] == (4, 4)
    with pytest.raises(GenerationCancelled):
        fn(dataclasses.replace(_request(), steps=10), lambda step, total: False)


def test_escape_cancels_and_leaves_the_scene_and_markers_exactly_as_they_were(addon, tiny_model):
    _user_scene(addon)
    before = scene_snapshot(addon)
    rec = Recorder()
    request = dataclasses.replace(_request(), steps=20)
    job = generate.start_job(request, str(tiny_model), "CPU")
    answers = _run(job, rec, events=["MOUSEMOVE", "ESC"])
    assert answers[0] == {"PASS_THROUGH"} and answers[1] in ({"RUNNING_MODAL"}, {"CANCELLED"})  # ESC consumed
    assert answers[-1] == {"CANCELLED"}
    assert job.state == "cancelled" and job.joints is None
    assert rec.reports == [("WARNING", "Generation cancelled; the scene is unchanged")]
    assert scene_snapshot(addon) == before


def test_failures_leave_the_scene_and_markers_exactly_as_they_were(addon, tiny_model, monkeypatch):
    _user_scene(addon)
    before = scene_snapshot(addon)
    rec = Recorder()  # the worker's error, as one line
    assert _run(generate.start_job(_request(), str(tiny_model.parent / "no_model"), "CPU"), rec)[-1] == {"CANCELLED"}
    assert rec.reports[0][0] == "ERROR" and "no_model/model_index.json: not a pipeline folder" in rec.reports[0][1]
    assert scene_snapshot(addon) == before
    unmappable_target(addon)  # keying fails after generation, once the markers are placed
    before = scene_snapshot(addon)
    rec = Recorder()
    assert _run(generate.start_job(_request(), str(tiny_model), "CPU"), rec)[-1] == {"CANCELLED"}
    assert rec.reports[0][0] == "ERROR" and "bone mapping" in rec.reports[0][1]
    assert scene_snapshot(addon) == before
    addon.mdd.target = None  # a new rig, keying fails: the rig and the markers go
    before = scene_snapshot(addon)
    from blender_addon import keying

    monkeypatch.setattr(keying, "_fill_action", lambda *a: (_ for _ in ()).throw(RuntimeError("injected")))
    with pytest.raises(RuntimeError, match="injected"):  # bpy.ops raises what the operator reported as an error
        bpy.ops.mdd.generate()
    assert scene_snapshot(addon) == before
