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


def _fake_worker(tmp_path, body: str):
    """An executable standing in for ``<python> -m mdd_core.worker``: says it is ready, then ``body``."""
    fake = tmp_path / "python"
    fake.write_text(f'#!{sys.executable}\nimport json, sys, time\n'
                    'print(json.dumps({"event": "ready", "device": "cpu"}), flush=True)\n' + body)
    fake.chmod(0o755)
    return fake


def test_a_silent_worker_is_pinged_then_killed_and_the_next_request_gets_a_fresh_one(tmp_path):
    """Its reader hangs (reads lines, never answers, not even a ping): the job fails in one line, the
    worker is killed, and ``shared_worker`` starts a new process for the next request."""
    from blender_addon.worker_client import shared_worker

    fake = _fake_worker(tmp_path, "for line in sys.stdin:\n    pass\n")
    client = shared_worker(str(fake))
    job = GenerationJob(client, GenerationRequest((("a person walks", 40),), steps=2), ping_after=0.3,
                        dead_after=0.5)
    assert _until_finished(job, timeout=10) == "failed"
    assert "stopped answering (no reply to a ping in 0.5 s)" in job.error and "\n" not in job.error
    assert not client.alive
    again = shared_worker(str(fake))
    assert again is not client and again.alive
    again.kill()


def test_a_worker_that_dies_mid_generation_fails_the_job_with_its_last_words(tmp_path):
    body = ('line = sys.stdin.readline()\nrid = json.loads(line)["id"]\n'
            'print(json.dumps({"event": "progress", "id": rid, "step": 1, "total": 2}), flush=True)\n'
            'print("CUDA out of memory", file=sys.stderr, flush=True)\nsys.exit(3)\n')
    client = WorkerClient(str(_fake_worker(tmp_path, body)))
    job = GenerationJob(client, GenerationRequest((("a person walks", 40),), steps=2))
    assert _until_finished(job, timeout=10) == "failed" and job.step == 1
    assert "exited with code 3: CUDA out of memory" in job.error
    assert "needs mdd_core" not in job.error  # it was ready: the hint about the Python would mislead
    with pytest.raises(WorkerError, match="exited with code 3"):
        job.wait()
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
