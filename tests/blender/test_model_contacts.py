"""The model's own foot contacts (the features' last four columns) reach the keyer's foot lock: in process, through
the worker (modal and blocking) and in batch mode; with foot lock off they change nothing; an edit has none."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from addon_helpers import Recorder, build_target_armature, drive_modal, fixture_motion, target_rest_y  # noqa: E402

from blender_addon import batch, generate, retarget, worker_client  # noqa: E402
from blender_addon import bone_names as bn  # noqa: E402
from blender_addon import retarget_math as rm  # noqa: E402

PROMPT, EDIT = "a person walks forward", "a person jumps"
REQUEST = generate.GenerationRequest(((PROMPT, 40),), samples=2, scale=1.5, steps=2, seed=5)


def _pipeline_output(tiny_model, request):
    from mdd_core.pipeline import cached_pipeline
    from mdd_core.timeline import run_request

    return run_request(cached_pipeline(str(tiny_model), "cpu"), request)


@pytest.fixture
def threshold(tiny_model, monkeypatch):
    """The tiny model's contact columns never pass 0.5 (no contact at all): split them at their median instead,
    in both readers (the in-process path's and the worker client's), so that the contacts compared say something."""
    f = _pipeline_output(tiny_model, REQUEST).features[..., -4:]
    assert (f <= 0.5).all()
    cut = float(np.median(f))

    def split(features, frames=None):
        return rm.contacts_from_features(features, frames, threshold=cut)

    monkeypatch.setattr(generate, "contacts_from_features", split)
    monkeypatch.setattr(worker_client, "contacts_from_features", split)
    return cut


def _expected(tiny_model, request, cut):
    out = _pipeline_output(tiny_model, request)
    contacts = rm.contacts_from_features(out.features, out.joints.shape[1], threshold=cut)
    assert contacts.shape == (request.samples, request.frames, 4) and 0 < contacts.mean() < 1
    return contacts


def _mixamo(scale: float = 1.2):
    return build_target_armature({j: "mixamorig:" + b for j, b in bn.PRESETS["MIXAMO"].items()},
                                 target_rest_y(np.full(22, scale)), units=100.0)  # fmt: skip


def evaluated_joints(obj, frames) -> np.ndarray:
    """Heads (T, 22, 3) of the Mixamo bones in the evaluated pose, armature space."""
    bones = ["mixamorig:" + bn.PRESETS["MIXAMO"][j] for j in rm.pm.JOINT_NAMES]
    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        out.append([np.array(ev.pose.bones[b].head) for b in bones])
    return np.array(out) / 100.0


def _recording(calls: list, **options):
    inner = retarget.motion_keyer(**options)

    def key(obj, joints, **kw):
        calls.append(kw.get("contacts"))
        return inner(obj, joints, **kw)

    return key


def test_both_paths_give_the_contacts_of_the_pipelines_features(tiny_model, threshold, one_thread_workers):
    expected = _expected(tiny_model, REQUEST, threshold)
    for in_process in (True, False):
        out = generate.find_generate_fn(str(tiny_model), "CPU", in_process=in_process)(REQUEST, None)
        assert isinstance(out, generate.Generated) and out.contacts.dtype == bool
        np.testing.assert_array_equal(out.contacts, expected, err_msg=f"in_process={in_process}")


def test_the_keyer_gets_them_in_process_and_from_the_modal_worker_job(bpy_scene, tiny_model, threshold,
                                                                      one_thread_workers):  # fmt: skip
    expected = _expected(tiny_model, REQUEST, threshold)
    rig, calls = _mixamo(), []
    fn = generate.find_generate_fn(str(tiny_model), "CPU", in_process=True)
    keyed = generate.generate_into_scene(bpy_scene, REQUEST, fn, target=rig, keyer=_recording(calls))
    np.testing.assert_array_equal(calls[-1], expected)
    for k, act in enumerate(keyed.actions):  # kept with the sample, for an edit of it
        np.testing.assert_array_equal(generate.stored_contacts(act, 40), expected[k])
    with_model = evaluated_joints(rig, range(1, 41))

    job = generate.start_job(REQUEST, str(tiny_model), "CPU")  # the panel's modal path: the result goes to on_done
    done = lambda context, result: generate.generate_into_scene(  # noqa: E731
        context.scene, REQUEST, lambda *_: result, target=rig, keyer=_recording(calls)).obj.name
    assert drive_modal(job, done, Recorder())[-1] == {"FINISHED"}
    np.testing.assert_array_equal(calls[-1], expected)
    np.testing.assert_allclose(evaluated_joints(rig, range(1, 41)), with_model, rtol=0, atol=1e-4)

    generate.generate_into_scene(bpy_scene, REQUEST, lambda *_: fn(REQUEST, None).joints, target=rig,
                                 keyer=_recording(calls))  # fmt: skip
    assert calls[-1] is None  # joints only: the keyer finds the contacts in the motion
    assert np.abs(evaluated_joints(rig, range(1, 41)) - with_model).max() > 1e-3  # so the model's were used


def test_with_foot_lock_off_the_contacts_change_nothing(bpy_scene):
    motion = fixture_motion("01_walk_turn")[:60]
    contacts = np.zeros((60, 4), dtype=bool)
    contacts[::2] = True
    poses = {}
    for lock in (False, True):
        for given in (None, contacts):
            rig = _mixamo()
            retarget.motion_keyer(foot_lock=lock)(rig, motion, name="walk", scene=bpy_scene, contacts=given)
            poses[lock, given is None] = evaluated_joints(rig, range(1, 61))
    np.testing.assert_array_equal(poses[False, True], poses[False, False])
    assert np.abs(poses[True, True] - poses[True, False]).max() > 1e-3


def test_an_edit_has_no_contacts_on_either_path_and_still_keys(bpy_scene, tiny_model, one_thread_workers):
    clip = generate.find_generate_fn(str(tiny_model), "CPU", in_process=True)(
        generate.GenerationRequest(((PROMPT, 80),), steps=2, seed=5), None).joints[0]
    request = generate.EditRequest("edit", EDIT, clip, begin=40, end=60, steps=2, seed=7)
    out = generate.find_generate_fn(str(tiny_model), "CPU", in_process=True)(request, None)
    assert out.contacts is None
    job = generate.start_job(request, str(tiny_model), "CPU")
    job.wait()
    assert job.contacts is None and job.result.contacts is None
    np.testing.assert_allclose(job.joints, out.joints, rtol=0, atol=1e-5)
    calls: list = []
    keyed = generate.generate_into_scene(bpy_scene, request, lambda *_: job.result, target=_mixamo(),
                                         keyer=_recording(calls))  # fmt: skip
    assert calls == [None] and len(keyed.actions) == 1  # no sample to keep contacts from: the motion's own


def test_batch_prompt_keys_with_the_models_contacts(tmp_path, tiny_model, threshold, monkeypatch):
    argv = ["--prompt", PROMPT, "--model", str(tiny_model), "--frames", "40", "--samples", "2", "--steps", "2",
            "--seed", "5", "--scale", "1.5", "--out", str(tmp_path / "s.blend")]  # fmt: skip
    calls: list = []
    monkeypatch.setattr(batch, "motion_keyer", lambda **options: _recording(calls, **options))
    assert batch.main(argv) == 0
    np.testing.assert_array_equal(calls[0], _expected(tiny_model, REQUEST, threshold))
