"""The add-on's worker client without bpy: a missing Python, a worker that cannot start, one that dies."""

from __future__ import annotations

import os
import sys
import time

import pytest

from blender_addon.worker_client import GenerationJob, WorkerClient, WorkerError
from mdd_core.request import GenerationRequest


def _until_finished(job: GenerationJob, timeout: float = 30.0) -> str:
    deadline = time.monotonic() + timeout
    while not job.finished:
        assert time.monotonic() < deadline
        job.poll(0.1)
    return job.state


def test_missing_python_is_named():
    with pytest.raises(WorkerError, match="Worker Python '/no/python': no such file"):
        WorkerClient("/no/python")


def test_a_python_without_mdd_core_fails_the_job_with_its_error(tmp_path):
    """A bare interpreter (isolated mode: no venv, no PYTHONPATH) has no mdd_core: the job fails saying so."""
    bare = tmp_path / "python"
    base = os.path.join(sys.base_prefix, "bin", "python3")
    bare.write_text(f'#!/bin/sh\nexec "{base}" -I "$@"\n')
    bare.chmod(0o755)
    client = WorkerClient(str(bare))
    job = GenerationJob(client, GenerationRequest((("a person walks", 40),), steps=2))
    assert _until_finished(job) == "failed"
    assert "exited with code 1" in job.error and "No module named 'mdd_core'" in job.error
    assert "needs mdd_core and torch" in job.error
    assert job.status_text.startswith("MDD: failed:")
    with pytest.raises(WorkerError, match="No module named 'mdd_core'"):
        job.wait()
    client.close()


def test_cancel_of_a_worker_that_does_not_answer_kills_it(tmp_path):
    """A worker stuck before its first step is killed ``cancel_grace`` seconds after Cancel."""
    stuck = tmp_path / "python"
    stuck.write_text("#!/bin/sh\nexec sleep 30\n")
    stuck.chmod(0o755)
    client = WorkerClient(str(stuck))
    job = GenerationJob(client, GenerationRequest((("a person walks", 40),), steps=2), cancel_grace=0.3)
    assert job.poll(0.1) == "starting" and job.progress == 0.0
    job.cancel()
    assert job.status_text == "MDD: cancelling..."
    assert _until_finished(job, timeout=10) == "cancelled" and not client.alive
    client.close()


def test_an_edit_writes_its_clip_beside_the_worker_and_removes_it(tmp_path):
    """The clip of an edit goes to ``mdd-worker-<pid>-in-*`` (removed as stale once that pid is gone, by the
    worker's own rule) and is removed when the job ends; the folder goes with the worker (here killed: it did
    not stop after Cancel)."""
    import numpy as np

    from blender_addon import worker_client
    from mdd_core.edit_plan import EditRequest
    from mdd_core.worker import RESULTS_PREFIX

    assert worker_client.WORKER_PREFIX == RESULTS_PREFIX
    stuck = tmp_path / "python"
    stuck.write_text("#!/bin/sh\nexec sleep 30\n")
    stuck.chmod(0o755)
    client = WorkerClient(str(stuck))
    joints = np.random.default_rng(0).normal(size=(60, 22, 3)).astype(np.float32)
    job = GenerationJob(client, EditRequest("edit", "a person jumps", joints, begin=20, end=40), cancel_grace=0.2)
    clip = job._input
    assert clip.parent.name.startswith(f"{RESULTS_PREFIX}{client.proc.pid}-in-")
    assert np.array_equal(np.load(clip, allow_pickle=False), joints)
    job.cancel()
    assert _until_finished(job, timeout=10) == "cancelled" and not client.alive
    assert not clip.exists() and not clip.parent.exists()
    client.close()
