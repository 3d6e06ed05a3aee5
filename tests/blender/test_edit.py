"""Editing a generated sample in Blender (issue 20): the joints stored with each sample's action, Regenerate Range
and Extend (``mdd.edit``) in process and through the worker's ``edit`` command, cancel and failures, bad ranges.

The tiny saved pipeline (``tests/blender/conftest.py``) generates an 80-frame sample first; the expected
motion is ``mdd_core.editing`` called directly with the same request and seed.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("one_thread_workers")]

from addon_helpers import (  # noqa: E402
    Recorder,
    build_target_armature,
    drive_modal,
    evaluated_joints,
    scene_snapshot,
    target_rest_y,
)

from blender_addon import generate, keying, modal, operators  # noqa: E402
from blender_addon.bone_names import PRESETS  # noqa: E402
from blender_addon.keying import JOINTS_PROP, source_joints  # noqa: E402

ROOT = str(Path(__file__).resolve().parents[2])
PROMPT, EDIT = "a person walks forward", "a person jumps"
FRAMES = 80


@pytest.fixture
def addon(bpy_scene, tiny_model, monkeypatch):
    """The add-on enabled (legacy path) on the tiny pipeline; one 80-frame sample generated in process on a new
    SMPL-22 rig; the edit settings: 1 sample, 2 steps, seed 7. Workers live on to the module's end."""
    import addon_utils

    from blender_addon import worker_client

    monkeypatch.setattr(worker_client, "close_workers", lambda: None)
    if ROOT not in sys.path:
        sys.path.append(ROOT)
    addon_utils.enable("blender_addon", default_set=True, handle_error=lambda e: (_ for _ in ()).throw(e))
    bpy.context.preferences.addons["blender_addon"].preferences.model_dir = str(tiny_model)
    s = bpy_scene.mdd
    s.prompt, s.length_unit, s.length_frames, s.samples, s.steps, s.seed, s.guidance_scale = (
        PROMPT, "FRAMES", FRAMES, 1, 2, 5, 1.5)  # fmt: skip
    s.use_model_defaults = False
    yield bpy_scene
    addon_utils.disable("blender_addon", default_set=True)


def _generated(scene):
    """Generate one sample (in process); then the edit's settings. Returns the rig and the sample's action."""
    assert bpy.ops.mdd.generate() == {"FINISHED"}
    s = scene.mdd
    s.edit_prompt, s.seed = EDIT, 7
    return s.target, s.target.animation_data.action


def _preview(scene, first: int, last: int) -> None:
    scene.use_preview_range = True
    scene.frame_preview_start, scene.frame_preview_end = first, last


def _pipe(tiny_model):
    from mdd_core.pipeline import cached_pipeline

    return cached_pipeline(str(tiny_model), "cpu")


def _expected(tiny_model, request) -> np.ndarray:
    from mdd_core.editing import edit_motion, extend_motion

    sampling = {"samples": request.samples, "steps": request.steps, "seed": request.seed, "scale": request.scale}
    if request.kind == "edit":
        return edit_motion(_pipe(tiny_model), request.joints, request.begin, request.end, EDIT, **sampling).joints
    return extend_motion(_pipe(tiny_model), request.joints, request.new_frames, EDIT, **sampling).joints


def _pair_distances(j: np.ndarray) -> np.ndarray:
    return np.linalg.norm(j[:, :, None] - j[:, None, :], axis=-1)


def test_each_sample_keeps_its_joints_exactly_through_save_and_reload(addon, tiny_model, tmp_path):
    addon.mdd.samples = 2
    assert bpy.ops.mdd.generate() == {"FINISHED"}
    request = operators.settings_request(bpy.context)
    reference = generate.find_generate_fn(str(tiny_model), "CPU", in_process=True)(request, None).joints
    actions = [bpy.data.actions[f"{PROMPT} [{k}]"] for k in range(2)]
    for k, act in enumerate(actions):
        assert act[JOINTS_PROP].typecode == "f" and len(act[JOINTS_PROP]) == FRAMES * 66
        assert np.array_equal(source_joints(act), reference[k].astype(np.float32))  # bit for bit
        assert act[keying.FRAME_START_PROP] == 1
    path = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    for k in range(2):
        assert np.array_equal(source_joints(bpy.data.actions[f"{PROMPT} [{k}]"]), reference[k].astype(np.float32))
    act = bpy.data.actions[f"{PROMPT} [0]"]
    del act[JOINTS_PROP]
    with pytest.raises(ValueError, match="holds no generated joints"):
        source_joints(act)


def test_the_cost_of_storing_a_196_frame_sample(bpy_scene, capsys):
    """Measured, printed with -s: the ID property's write and read time and its size in the .blend."""
    act = bpy.data.actions.new("cost")
    joints = np.random.default_rng(0).normal(size=(196, 22, 3)).astype(np.float32)
    t0 = time.perf_counter()
    act[JOINTS_PROP] = joints.ravel()
    t1 = time.perf_counter()
    back = source_joints(act)
    t2 = time.perf_counter()
    assert np.array_equal(back, joints) and act[JOINTS_PROP].typecode == "f"
    with capsys.disabled():
        print(f"\n[edit] 196-frame joints: {joints.nbytes / 1024:.1f} KiB, write {1e6 * (t1 - t0):.0f} us, "
              f"read {1e6 * (t2 - t1):.0f} us")
    assert t1 - t0 < 0.05 and t2 - t1 < 0.05


def test_regenerate_range_keeps_the_frames_before_it_and_adds_one_action(addon, tiny_model):
    obj, source = _generated(addon)
    src = source_joints(source)
    heads = evaluated_joints(obj, np.arange(1, FRAMES + 1))
    before = len(bpy.data.actions)
    _preview(addon, 21, 48)  # scene frames 21..48 = motion frames 20..47 (keys start at frame 1)
    request = operators.edit_request(bpy.context, "RANGE")
    assert (request.begin, request.end, request.source) == (20, 48, source.name)
    assert bpy.ops.mdd.edit(kind="RANGE") == {"FINISHED"}  # background: blocking, in process
    assert len(bpy.data.actions) == before + 1 and addon.mdd.target == obj
    edited = obj.animation_data.action
    assert edited.name == f"edit: {EDIT} [0]" and edited["mdd_edit_source"] == source.name
    assert (edited["mdd_edit_start_frame"], edited["mdd_edit_end_frame"]) == (20, 48)
    expected = _expected(tiny_model, request)
    got = source_joints(edited)
    assert np.array_equal(got, expected[0])  # the editing core's own result, same seed
    assert np.array_equal(got[:20], src[:20])
    new_heads = evaluated_joints(obj, np.arange(1, FRAMES + 1))
    np.testing.assert_allclose(new_heads[:20], heads[:20], rtol=0, atol=1e-5)  # frames 1..20 as the source's
    assert not np.allclose(new_heads[20:48], heads[20:48], atol=1e-3)  # the range is new
    # after the range: the source moved rigidly (about Y, in XZ) to continue from the generated root
    np.testing.assert_allclose(_pair_distances(new_heads[48:]), _pair_distances(heads[48:]), atol=1e-4)
    np.testing.assert_allclose(new_heads[48:, :, 1], heads[48:, :, 1], atol=1e-4)
    assert [t.name for t in obj.animation_data.nla_tracks] == [source.name, edited.name]
    assert bpy.ops.mdd.activate_sample(action=source.name) == {"FINISHED"}  # the source stays, unchanged
    np.testing.assert_allclose(evaluated_joints(obj, [1, 40, 80]), heads[[0, 39, 79]], atol=1e-6)


@pytest.mark.parametrize(("first", "last", "kept"), [(1, 24, slice(24, FRAMES)), (57, FRAMES, slice(0, 56))])
def test_an_edit_of_either_end_keeps_every_other_frame_exactly(addon, first, last, kept):
    """At the clip's start the rest is the source's unmoved; to the clip's end, everything before it."""
    obj, source = _generated(addon)
    heads = evaluated_joints(obj, np.arange(1, FRAMES + 1))
    _preview(addon, first, last)
    assert bpy.ops.mdd.edit(kind="RANGE") == {"FINISHED"}
    assert np.array_equal(source_joints(obj.animation_data.action)[kept], source_joints(source)[kept])
    new_heads = evaluated_joints(obj, np.arange(1, FRAMES + 1))
    np.testing.assert_allclose(new_heads[kept], heads[kept], rtol=0, atol=1e-5)
    assert not np.allclose(new_heads[first - 1:last], heads[first - 1:last], atol=1e-3)


def test_extend_adds_seconds_after_the_sample(addon, tiny_model):
    obj, source = _generated(addon)
    heads = evaluated_joints(obj, np.arange(1, FRAMES + 1))
    addon.mdd.extend_seconds = 2.0
    assert bpy.ops.mdd.edit(kind="EXTEND") == {"FINISHED"}
    edited = obj.animation_data.action
    assert edited.name == f"extend: {EDIT} [0]" and addon.frame_end == FRAMES + 40
    assert len(source_joints(edited)) == FRAMES + 40
    np.testing.assert_allclose(evaluated_joints(obj, np.arange(1, FRAMES + 1)), heads, rtol=0, atol=1e-5)


def test_the_modal_edit_through_the_worker_equals_the_core_and_cancel_leaves_the_scene(addon, tiny_model):
    obj, source = _generated(addon)
    _preview(addon, 31, 60)
    request = operators.edit_request(bpy.context, "RANGE")
    snapshot = scene_snapshot(addon)
    # Esc: cancelled, the scene exactly as it was, the clip's file gone
    job = generate.start_job(request, str(tiny_model), "CPU")
    clip = Path(job._input)
    assert clip.is_file() and clip.parent.name.startswith(f"mdd-worker-{job.client.proc.pid}-in-")
    rec = Recorder()
    done = lambda context, joints: operators.key_generated(context, request, joints, target=obj.name)  # noqa: E731
    answers = drive_modal(job, done, rec, events=["MOUSEMOVE", "ESC"])
    assert answers[-1] == {"CANCELLED"} and job.state == "cancelled" and not clip.exists()
    assert rec.reports == [("WARNING", "Generation cancelled; the scene is unchanged")]
    assert scene_snapshot(addon) == snapshot
    # the worker's edit: the core's joints, keyed as one new action
    job = generate.start_job(request, str(tiny_model), "CPU")
    rec = Recorder()
    assert drive_modal(job, done, rec)[-1] == {"FINISHED"}
    assert job.generated == (30, 60) and not Path(job._input or clip).exists()
    np.testing.assert_allclose(job.joints, _expected(tiny_model, request), rtol=0, atol=1e-5)
    assert len(bpy.data.actions) == len(snapshot["actions"]) + 1
    assert rec.reports[-1][0] == "INFO" and "scene frames 31-60 generated from 'a person jumps'" in rec.reports[-1][1]
    fractions = [f for f, _ in rec.updates]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0


def test_failures_report_one_error_and_leave_the_scene_exactly_as_it_was(addon, tiny_model, tmp_path, monkeypatch):
    obj, source = _generated(addon)
    _preview(addon, 21, 48)
    request = operators.edit_request(bpy.context, "RANGE")
    snapshot = scene_snapshot(addon)
    rec = Recorder()  # the worker's error (no model there)
    done = lambda context, joints: operators.key_generated(context, request, joints, target=obj.name)  # noqa: E731
    assert drive_modal(generate.start_job(request, str(tmp_path / "none"), "CPU"), done, rec)[-1] == {"CANCELLED"}
    assert rec.reports[0][0] == "ERROR" and "not a pipeline folder" in rec.reports[0][1]
    assert scene_snapshot(addon) == snapshot
    with monkeypatch.context() as mp:  # keying fails after the edit was generated (in process)
        mp.setattr(keying, "_fill_action", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("injected failure")))
        with pytest.raises(RuntimeError, match="injected failure"):
            bpy.ops.mdd.edit(kind="RANGE")
    assert scene_snapshot(addon) == snapshot
    with monkeypatch.context() as mp:
        mp.setattr(operators, "find_generate_fn", lambda *a, **k: lambda r, c: (_ for _ in ()).throw(
            generate.GenerationCancelled("generation cancelled at step 1")))  # fmt: skip
        assert bpy.ops.mdd.edit(kind="RANGE") == {"CANCELLED"}
    assert scene_snapshot(addon) == snapshot


@pytest.mark.parametrize(("first", "last", "message"), [
    (61, 100, "frames 61-100 (preview range): outside the sample (frames 1-80)"),
    (0, 30, "frames 0-30 (preview range): outside the sample"),
    (21, 24, "frames 21-24 (preview range): range 1:1.2 s: too short; edit at least 0.4 s"),
    (1, 80, "frames 1-80 (preview range): the whole sample"),
])  # fmt: skip
def test_bad_ranges_give_one_error_and_no_change(addon, first, last, message):
    _generated(addon)
    _preview(addon, first, last)
    snapshot = scene_snapshot(addon)
    with pytest.raises(RuntimeError) as err:
        bpy.ops.mdd.edit(kind="RANGE")
    text = str(err.value).strip()
    assert message in text and text.count("\n") == 0, text
    assert scene_snapshot(addon) == snapshot and modal.active() is None


def test_no_edit_without_a_sample_or_its_joints(addon):
    assert not bpy.ops.mdd.edit.poll()  # no target yet
    with pytest.raises(ValueError, match="no target; generate a motion"):
        operators.edit_request(bpy.context, "RANGE")
    _, source = _generated(addon)
    assert bpy.ops.mdd.edit.poll()
    addon.mdd.edit_prompt = " "
    assert not bpy.ops.mdd.edit.poll()
    with pytest.raises(ValueError, match="prompt: the prompt is empty"):
        operators.edit_request(bpy.context, "EXTEND")
    addon.mdd.edit_prompt = EDIT
    del source[JOINTS_PROP]  # keyed by an earlier version
    assert not bpy.ops.mdd.edit.poll()
    with pytest.raises(ValueError, match="holds no generated joints"):
        operators.edit_request(bpy.context, "RANGE")


def test_the_panel_shows_the_edit_box_on_a_sample(addon):
    from test_samples_panel import _draw

    assert not [op for op, *_ in _draw().ops if op == "mdd.edit"]  # nothing to edit yet
    _generated(addon)
    _preview(addon, 21, 48)
    layout = _draw()
    assert [(op, props.kind) for op, _, props in layout.ops if op == "mdd.edit"] == [("mdd.edit", "RANGE"),
                                                                                      ("mdd.edit", "EXTEND")]
    assert {"edit_prompt", "extend_seconds"} <= set(layout.props)


def test_an_edit_on_a_retargeted_armature_goes_through_the_same_keyer(addon, tiny_model, monkeypatch):
    # the tiny model predicts no foot contact at all: say it predicted the motion's own, as a trained one nearly
    # does, so that the lock has contacts to keep (with none kept, one made in the range moves the whole foot)
    from blender_addon import retarget_math as rm

    in_process = generate._in_process_fn

    def with_contacts(*args):
        fn = in_process(*args)

        def run(request, callback=None):
            out = fn(request, callback)
            return out if out.contacts is None else out._replace(contacts=rm.foot_contacts(out.joints, toes=True))

        return run

    monkeypatch.setattr(generate, "_in_process_fn", with_contacts)
    rig = build_target_armature({j: "mixamorig:" + b for j, b in PRESETS["MIXAMO"].items()},
                                target_rest_y(np.ones(22)), units=100.0)  # fmt: skip
    addon.mdd.target = rig
    _, source = _generated(addon)
    model = generate.stored_contacts(source, FRAMES)
    assert model is not None and 0 < model.mean() < 1  # the model's contacts, kept for the edit
    assert "mdd_root_scale" in source and np.array_equal(
        source_joints(source).shape, (FRAMES, 22, 3))  # the SMPL joints, not the retargeted pose
    bones = ["mixamorig:" + PRESETS["MIXAMO"][j] for j in ("pelvis", "L_knee", "R_wrist", "head")]

    def heads(frames):
        out = []
        for f in frames:
            addon.frame_set(int(f))
            out.append([np.array(rig.matrix_world @ rig.pose.bones[b].head) for b in bones])
        return np.array(out)

    kept = heads(range(1, 41))
    _preview(addon, 41, 60)
    assert bpy.ops.mdd.edit(kind="RANGE") == {"FINISHED"}
    edited = rig.animation_data.action
    assert edited.name == f"edit: {EDIT} [0]" and "mdd_root_scale" in edited
    kept_contacts = generate.stored_contacts(edited, FRAMES)  # the source's where the edit keeps its frames
    assert np.array_equal(kept_contacts[:40], model[:40]) and np.array_equal(kept_contacts[60:], model[60:])
    diff = np.linalg.norm(heads(range(1, 41)) - kept, axis=-1)
    print("\n[edit] retarget, foot lock on: max |head difference| before the range per bone (mm):",
          np.round(diff.max(axis=0) * 1e3, 3), "first frame over 0.01 mm:", np.argmax(diff.max(axis=1) > 1e-5) + 1)
    assert diff[:, [0, 2, 3]].max() < 1e-5  # the pelvis, the wrist and the head as the source's
    assert diff.max() < 0.01  # the knee: foot lock pins each contact by its whole span (the edit changes some)
    addon.mdd.foot_lock = False  # without it, the retargeted frames before the range are the source's
    _, source = _generated(addon)
    kept = heads(range(1, 41))
    assert bpy.ops.mdd.edit(kind="RANGE") == {"FINISHED"}
    np.testing.assert_allclose(heads(range(1, 41)), kept, rtol=0, atol=1e-5)


def test_invoke_runs_the_edit_modal_through_the_worker(addon, tiny_model, monkeypatch):
    """``invoke`` as in the UI (Blender cannot run it headless: ``bpy.app.background`` is patched off, the window's
    timer and progress bar are a recorder): a worker job, the modal steps, then one new action."""
    import types

    obj, source = _generated(addon)
    _preview(addon, 21, 48)
    rec = Recorder()
    handlers = []
    fake_bpy = types.SimpleNamespace(**{k: getattr(bpy, k) for k in ("data", "path", "types", "ops")},
                                     app=types.SimpleNamespace(background=False))  # fmt: skip
    monkeypatch.setattr(operators, "bpy", fake_bpy)
    monkeypatch.setattr(modal, "BlenderProgress", lambda context: rec)
    context = types.SimpleNamespace(scene=addon, preferences=bpy.context.preferences,
                                    window_manager=types.SimpleNamespace(modal_handler_add=handlers.append))
    op = type("Op", (operators._ModalJob,), {})()  # the operator's own methods, without Blender's registration
    op.kind, op.report = "RANGE", rec.report
    before = len(bpy.data.actions)
    request = operators.edit_request(bpy.context, "RANGE")  # what invoke sends: the source sample's edit
    assert operators.MDD_OT_edit.invoke(op, context, None) == {"RUNNING_MODAL"} and handlers == [op]
    assert modal.active() is op._run and not bpy.ops.mdd.edit.poll()  # one run at a time
    deadline = time.monotonic() + 60
    answer = {"PASS_THROUGH"}
    while answer == {"PASS_THROUGH"}:
        assert time.monotonic() < deadline
        time.sleep(modal.TIMER_STEP / 2)
        answer = operators.MDD_OT_edit.modal(op, bpy.context, types.SimpleNamespace(type="TIMER"))
    assert answer == {"FINISHED"}, rec.reports
    assert len(bpy.data.actions) == before + 1 and obj.animation_data.action.name == f"edit: {EDIT} [0]"
    assert modal.active() is None and rec.ended == 1
    np.testing.assert_allclose(source_joints(obj.animation_data.action), _expected(tiny_model, request)[0],
                               rtol=0, atol=1e-5)  # fmt: skip


MOCAP = Path(__file__).resolve().parents[1] / "data" / "mocap"


@pytest.mark.parametrize("clip", ["cmu/bvh_max/131_01.bvh.xz", "foreign/bvh_matlab_optitrack_louise.bvh.xz"],
                         ids=["cmu_131_01", "optitrack_arena"])
def test_an_imported_real_clip_is_edited_keeping_its_frames(addon, tmp_path, clip):
    """A real take (a CMU BVH, an OptiTrack Arena BVH) read by the mocap importer, keyed with Import Joints,
    then Regenerate Range: the frames before the range are the take's own, those after it move rigidly."""
    from mdd_core.editing import read_motion

    take = read_motion(MOCAP / clip)
    path = tmp_path / "take.npy"
    np.save(path, take)
    assert bpy.ops.mdd.import_joints(filepath=str(path)) == {"FINISHED"}
    s = addon.mdd
    obj = s.target
    assert np.array_equal(source_joints(obj.animation_data.action), take)  # stored exactly on import
    heads = evaluated_joints(obj, np.arange(1, len(take) + 1))
    s.edit_prompt, s.seed = EDIT, 7
    _preview(addon, 21, 52)  # motion frames 20..51
    assert bpy.ops.mdd.edit(kind="RANGE") == {"FINISHED"}
    edited = obj.animation_data.action
    assert np.array_equal(source_joints(edited)[:20], take[:20])
    new_heads = evaluated_joints(obj, np.arange(1, len(take) + 1))
    np.testing.assert_allclose(new_heads[:20], heads[:20], rtol=0, atol=5e-5)  # float32 keys: 0.05 mm
    np.testing.assert_allclose(_pair_distances(new_heads[52:]), _pair_distances(heads[52:]), atol=1e-4)
