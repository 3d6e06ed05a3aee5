"""The JSON-lines worker (SPEC §13): real subprocesses on a tiny saved pipeline, and the cancel path in process."""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from mdd_core.pipeline import MDDPipeline
from mdd_core.worker import Worker

REPO = Path(__file__).resolve().parents[1]
PROMPT = "a person walks forward"


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory) -> Path:
    from test_pipeline import tiny_pipeline

    folder = tmp_path_factory.mktemp("worker") / "model"
    tiny_pipeline().save_pretrained(folder)
    return folder


class Proc:
    """A worker subprocess with line helpers."""

    def __init__(self) -> None:
        env = dict(os.environ, OMP_NUM_THREADS="1", HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1")
        self.p = subprocess.Popen([sys.executable, "-m", "mdd_core.worker", "--threads", "1"], cwd=REPO, env=env,
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
        self.ready = self.read()

    def send(self, *messages: dict) -> None:
        self.p.stdin.write(b"".join(json.dumps(m).encode() + b"\n" for m in messages))
        self.p.stdin.flush()

    def read(self) -> dict:
        line = self.p.stdout.readline()
        assert line, f"worker exited: {self.p.stderr.read().decode()[-2000:]}"
        return json.loads(line)

    def until_done(self, request_id: str) -> list[dict]:
        events = []
        while True:
            ev = self.read()
            events.append(ev)
            if ev.get("id") == request_id and ev["event"] in ("result", "error", "cancelled"):
                return events

    def close(self) -> int:
        self.p.stdin.close()
        rc = self.p.wait(timeout=30)
        self.p.stdout.close()
        self.p.stderr.close()
        return rc


@pytest.fixture(scope="module")
def workers():
    """One worker process for the module (a start costs seconds); a new one if a test shut it down."""
    procs: list[Proc] = []

    def get() -> Proc:
        if not procs or procs[-1].p.poll() is not None:
            procs.append(Proc())
        return procs[-1]

    yield get
    for proc in procs:
        if proc.p.poll() is None:
            proc.close()


@pytest.fixture
def worker(workers) -> Proc:
    return workers()


def _generate(request_id: str, model: Path, device: str = "cpu", **request) -> dict:
    """A generate line: the tiny model, and a GenerationRequest as JSON (one 40-frame prompt unless told)."""
    body = {"segments": [[PROMPT, 40]], "samples": 2, "scale": 1.5, "steps": 3, "seed": 4, **request}
    return {"id": request_id, "cmd": "generate", "model": str(model), "device": device, "request": body}


def test_errors_are_one_line_and_the_worker_keeps_serving(worker, tiny_model):
    worker.send(_generate("bad", tiny_model, segments=[[PROMPT, 42]]))
    [ev] = worker.until_done("bad")
    assert ev == {"event": "error", "id": "bad", "message": "segment 1 ('a person walks forward'): 42 frames; "
                  "expected a whole number >= 40 and a multiple of 4"}  # fmt: skip
    worker.send(_generate("typo", tiny_model, sample=2))
    assert "unknown request fields ['sample']" in worker.until_done("typo")[-1]["message"]
    worker.send({**_generate("top", tiny_model), "prompt": PROMPT})
    assert "generate: unknown fields ['prompt']" in worker.until_done("top")[-1]["message"]
    worker.send(_generate("nomodel", tiny_model.parent / "nothing"))
    assert "not a pipeline folder" in worker.until_done("nomodel")[-1]["message"]
    if not torch.cuda.is_available():
        worker.send(_generate("gpu", tiny_model, device="cuda"))
        assert "sees no CUDA GPU; use 'cpu'" in worker.until_done("gpu")[-1]["message"]
    worker.send(_generate("dev", tiny_model, device="tpu"))
    assert "expected 'cpu', 'cuda' or 'cuda:N'" in worker.until_done("dev")[-1]["message"]
    worker.p.stdin.write(b"not json\n")
    worker.send({"cmd": "fly"})
    assert worker.read()["message"].startswith("request is not a JSON line")
    expected = "cmd 'fly': expected 'generate', 'edit', 'cancel', 'ping' or 'shutdown'"
    assert worker.read() == {"event": "error", "id": None, "message": expected}
    worker.send(_generate("ok", tiny_model, samples=1, seed=None))
    last = worker.until_done("ok")[-1]
    assert last["event"] == "result" and isinstance(last["seed"], int)
    Path(last["path"]).unlink()


def test_hostile_lines_get_one_error_each_and_the_reader_lives_on(worker, tiny_model):
    from mdd_core.worker import MAX_LINE_BYTES

    hostile = [b"[" * 100_000, b'{"cmd": "generate", "id": ' + b"[" * 50_000 + b"}", b"\xff\xfe{", b"[]", b'"x"',
               b'{"cmd": "generate", "id": {"a": 1}}', b'{"cmd": "generate", "request": []}',
               b'{"cmd": "generate", "request": {"segments": [[1, 2, 3]]}}', b"x" * (MAX_LINE_BYTES + 10)]
    for line in hostile:
        worker.p.stdin.write(line + b"\n")
    worker.p.stdin.flush()
    replies = [worker.read() for _ in hostile]
    assert all(r["event"] == "error" and "\n" not in r["message"] and len(r["message"]) <= 300 for r in replies)
    assert "refused (at most" in replies[-1]["message"]
    worker.send({"cmd": "ping", "id": "p1"})
    assert worker.read() == {"event": "pong", "id": "p1"}
    worker.send(_generate("after", tiny_model, steps=1))  # still serving
    last = worker.until_done("after")[-1]
    assert last["event"] == "result"
    Path(last["path"]).unlink()


def test_cancel_stops_the_request_and_the_worker_stays_usable(worker, tiny_model):
    worker.send(_generate("c1", tiny_model, steps=10), {"cmd": "cancel"})
    events = worker.until_done("c1")
    assert events[-1] == {"event": "cancelled", "id": "c1"}
    worker.send(_generate("c2", tiny_model, steps=10), _generate("c3", tiny_model), {"cmd": "cancel", "id": "c2"})
    assert worker.until_done("c2")[-1]["event"] == "cancelled"
    assert worker.until_done("c3")[-1]["event"] == "result"  # only c2 was cancelled


SEGMENTS = [["a person walks forward", 48], ["a person jumps", 40]]  # 12 + 10 tokens: one window each


def _timeline(request_id: str, model: Path, **request) -> dict:
    return _generate(request_id, model, **{"segments": SEGMENTS, "steps": 2, "seed": 3, "overlap": 2, **request})


def test_timeline_round_trip_matches_run_request(worker, tiny_model):
    from mdd_core.request import GenerationRequest
    from mdd_core.timeline import run_request

    worker.send(_timeline("t1", tiny_model))
    events = worker.until_done("t1")
    progress = [(e["step"], e["total"]) for e in events if e["event"] == "progress"]
    assert progress == [(1, 4), (2, 4), (3, 4), (4, 4)]  # two windows of two steps, counted together
    result = events[-1]
    assert result == {"event": "result", "id": "t1", "path": result["path"], "seed": 3, "samples": 2, "frames": 88,
                      "segments": 2, "windows": 2}  # fmt: skip
    path = Path(result["path"])
    with np.load(path, allow_pickle=False) as data:
        assert sorted(data.files) == ["features", "fps", "joints", "lengths", "prompts", "seam_frames",
                                      "segment_ends", "segment_starts"]  # fmt: skip
        got = {k: data[k] for k in data.files}
    path.unlink()
    assert got["joints"].shape == (2, 88, 22, 3) and got["features"].shape == (2, 88, 263)
    assert got["lengths"].tolist() == [88, 88] and float(got["fps"]) == 20.0
    assert got["segment_starts"].tolist() == [0, 48] and got["segment_ends"].tolist() == [48, 88]
    assert got["prompts"].tolist() == ["a person walks forward", "a person jumps"]
    assert got["seam_frames"].tolist() == [48]
    pipe = MDDPipeline.from_pretrained(tiny_model)
    pipe.set_progress_bar_config(disable=True)
    request = GenerationRequest(tuple(map(tuple, SEGMENTS)), samples=2, scale=1.5, steps=2, seed=3, overlap=2)
    ref = run_request(pipe, request)
    np.testing.assert_allclose(got["joints"], ref.joints, rtol=0, atol=1e-5)
    np.testing.assert_allclose(got["features"], ref.features, rtol=0, atol=1e-5)
    worker.send(_timeline("t2", tiny_model, overlap=None, seed=None, samples=1))  # the defaults
    last = worker.until_done("t2")[-1]
    assert last["event"] == "result" and isinstance(last["seed"], int) and last["frames"] == 88
    Path(last["path"]).unlink()


def test_timeline_errors_name_the_segment_and_cancel_stops_it(worker, tiny_model):
    worker.send(_timeline("short", tiny_model, segments=[["a person walks", 48], ["a person jumps", 20]]))
    [ev] = worker.until_done("short")
    assert ev["event"] == "error" and ev["message"].startswith("segment 2 ('a person jumps'): 20 frames; expected")
    worker.send(_timeline("str", tiny_model, segments="a person walks:5"))
    assert worker.until_done("str")[-1]["message"].startswith("segments must be a list of [prompt, frames]")
    worker.send(_timeline("none", tiny_model, segments=None))
    assert worker.until_done("none")[-1]["message"].startswith("segments must be a list")
    msg = _timeline("missing", tiny_model)
    del msg["request"]
    worker.send(msg)
    assert worker.until_done("missing")[-1]["message"].startswith("generate: 'request' (a GenerationRequest")
    worker.send(_timeline("ov", tiny_model, overlap=40))
    assert "overlap must be a whole number of tokens 0..39" in worker.until_done("ov")[-1]["message"]
    worker.send(_timeline("c1", tiny_model, steps=10), {"cmd": "cancel", "id": "c1"})
    assert worker.until_done("c1")[-1] == {"event": "cancelled", "id": "c1"}


def _clip(tiny_model: Path, tmp_path: Path) -> tuple[np.ndarray, Path]:
    """An 80-frame clip of the tiny model, saved as the add-on writes it (float32 .npy)."""
    pipe = MDDPipeline.from_pretrained(tiny_model)
    pipe.set_progress_bar_config(disable=True)
    joints = pipe(PROMPT, 80, samples=1, steps=2, seed=0).joints[0].astype(np.float32)
    np.save(tmp_path / "clip.npy", joints)
    return joints, tmp_path / "clip.npy"


def _edit(request_id: str, model: Path, joints: Path, **request) -> dict:
    body = {"kind": "edit", "prompt": "a person jumps", "begin": 20, "end": 48, "samples": 2, "steps": 3,
            "seed": 6, "scale": 1.5, **request}  # fmt: skip
    return {"id": request_id, "cmd": "edit", "model": str(model), "device": "cpu", "joints": str(joints),
            "request": body}  # fmt: skip


def test_edit_round_trip_equals_run_edit_in_process(worker, tiny_model, tmp_path):
    from mdd_core.edit_plan import EditRequest
    from mdd_core.editing import edit_motion, run_edit

    joints, path = _clip(tiny_model, tmp_path)
    pipe = MDDPipeline.from_pretrained(tiny_model)
    pipe.set_progress_bar_config(disable=True)
    for request_id, extra in (("e1", {}), ("x1", {"kind": "extend", "new_frames": 40, "begin": 0, "end": -1})):
        worker.send(_edit(request_id, tiny_model, path, **extra))
        events = worker.until_done(request_id)
        assert [(e["step"], e["total"]) for e in events if e["event"] == "progress"] == [(1, 3), (2, 3), (3, 3)]
        result = events[-1]
        assert result["event"] == "result" and result["seed"] == 6 and result["samples"] == 2
        with np.load(result["path"], allow_pickle=False) as data:
            got = {k: data[k] for k in data.files}
        Path(result["path"]).unlink()
        body = _edit(request_id, tiny_model, path, **extra)["request"]
        ref = run_edit(pipe, EditRequest.from_json(body, joints))
        np.testing.assert_array_equal(got["joints"], ref.joints)
        assert got["generated"].tolist() == list(ref.generated) == result["generated"]
        assert result["frames"] == got["segment_ends"].tolist()[0] == ref.total_frames
        assert np.array_equal(got["joints"][:, :20], np.broadcast_to(joints[:20], (2, 20, 22, 3)))
    assert result["kind"] == "extend" and result["frames"] == 120 and result["generated"] == [80, 120]
    direct = edit_motion(pipe, joints, 20, 48, "a person jumps", samples=2, steps=3, seed=6, scale=1.5)
    worker.send(_edit("e2", tiny_model, path))
    result = worker.until_done("e2")[-1]
    with np.load(result["path"], allow_pickle=False) as data:
        np.testing.assert_array_equal(data["joints"], direct.joints)  # run_edit is edit_motion
    Path(result["path"]).unlink()
    assert path.is_file()  # the client's file: read, never removed by the worker


@pytest.mark.parametrize(("extra", "message"), [
    ({"begin": 20, "end": 120}, "range 1:6 s: outside the clip (80 frames, 4 s)"),
    ({"begin": 20, "end": 24}, "range 1:1.2 s: too short; edit at least 0.4 s"),
    ({"begin": 0, "end": -1}, "covers the whole clip"),
    ({"kind": "extend", "new_frames": 2}, "seconds 0.1: too short"),
    ({"kind": "trim"}, "kind must be one of ('edit', 'extend')"),
    ({"prompt": " "}, "prompt: the prompt is empty"),
    ({"range": [1, 2]}, "unknown edit request fields ['range']"),
    ({"steps": 1000}, "steps must be"),
])  # fmt: skip
def test_bad_edits_are_one_error_line(worker, tiny_model, tmp_path, extra, message):
    _, path = _clip(tiny_model, tmp_path)
    worker.send(_edit("bad", tiny_model, path, **extra))
    [ev] = worker.until_done("bad")
    assert ev["event"] == "error" and message in ev["message"] and "\n" not in ev["message"], ev


def test_edit_input_files_are_checked(worker, tiny_model, tmp_path):
    np.save(tmp_path / "flat.npy", np.zeros((50, 3), np.float32))
    np.save(tmp_path / "objects.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    for name, joints, message in [("missing", tmp_path / "missing.npy", "missing.npy: file not found"),
                                  ("flat", tmp_path / "flat.npy", "expected joints of shape (T, 22, 3)"),
                                  ("pickle", tmp_path / "objects.npy", "not a readable .npy array"),
                                  ("bvh", tmp_path / "take.bvh", "'joints' (the path of a .npy file")]:
        worker.send(_edit(name, tiny_model, joints))
        [ev] = worker.until_done(name)
        assert ev["event"] == "error" and message in ev["message"], ev
    msg = _edit("nojoints", tiny_model, tmp_path / "x.npy")
    del msg["joints"]
    worker.send(msg)
    assert "'joints' (the path of a .npy file" in worker.until_done("nojoints")[-1]["message"]
    _, path = _clip(tiny_model, tmp_path)
    worker.send(_edit("c1", tiny_model, path, steps=10), {"cmd": "cancel", "id": "c1"})
    assert worker.until_done("c1")[-1] == {"event": "cancelled", "id": "c1"}


def test_generate_round_trip_matches_the_pipeline_then_shutdown(worker, tiny_model):
    """Last of the shared worker's tests: it ends it."""
    proc = worker
    assert proc.ready["event"] == "ready" and proc.ready["protocol"] == 4 and proc.ready["pid"] == proc.p.pid
    proc.send(_generate("r1", tiny_model))
    events = proc.until_done("r1")
    progress = [(e["step"], e["total"]) for e in events if e["event"] == "progress" and e["id"] == "r1"]
    assert progress == [(1, 3), (2, 3), (3, 3)]
    result = events[-1]
    assert result["event"] == "result" and result["seed"] == 4 and (result["samples"], result["frames"]) == (2, 40)
    path = Path(result["path"])
    with np.load(path, allow_pickle=False) as data:
        joints, features, lengths, fps = data["joints"], data["features"], data["lengths"], float(data["fps"])
        assert data["segment_starts"].tolist() == [0] and data["seam_frames"].tolist() == []
    assert joints.shape == (2, 40, 22, 3) and features.shape == (2, 40, 263) and lengths.tolist() == [40, 40]
    assert fps == 20.0
    pipe = MDDPipeline.from_pretrained(tiny_model)
    pipe.set_progress_bar_config(disable=True)
    ref = pipe(PROMPT, 40, samples=2, scale=1.5, steps=3, seed=4)  # a one-window request is the pipeline's call
    np.testing.assert_array_equal(joints, ref.joints)
    proc.send({"cmd": "shutdown"})
    assert proc.p.stdout.read() == b""  # nothing after the shutdown
    assert proc.close() == 0
    assert not path.parent.exists()  # the results folder goes with the worker


@pytest.mark.slow  # ~5 s: worker processes started and killed
def test_sigterm_removes_the_results_folder_and_stale_ones_go_at_the_next_start(workers, tiny_model, tmp_path):
    import signal

    from mdd_core.worker import remove_stale_results

    proc = workers()
    proc.send(_generate("r", tiny_model, steps=1))
    folder = Path(proc.until_done("r")[-1]["path"]).parent
    assert folder.is_dir() and folder.name.startswith(f"mdd-worker-{proc.p.pid}-")
    proc.p.send_signal(signal.SIGTERM)
    assert proc.p.wait(30) == 128 + signal.SIGTERM
    assert not folder.exists()
    gone, alive = tmp_path / "mdd-worker-999999999-abc", tmp_path / f"mdd-worker-{os.getpid()}-abc"
    gone.mkdir(), alive.mkdir()
    (gone / "result-0001.npz").write_bytes(b"x")
    assert remove_stale_results(str(tmp_path)) == [gone] and alive.is_dir()


def _feed(lines: queue.Queue):
    """stdin for ``Worker.serve``: yields queued (line, handled) pairs; sets ``handled`` once the line is processed."""
    while (item := lines.get()) is not None:
        line, handled = item
        yield line
        handled.set()  # the reader asks for the next line only after handling this one


def test_cancel_takes_effect_at_the_next_step_and_pipelines_are_cached(tiny_model, tmp_path, monkeypatch):
    from mdd_core import pipeline as pipeline_module

    monkeypatch.setattr(pipeline_module, "_CACHE", {})
    loads = []
    real = MDDPipeline.from_pretrained.__func__
    monkeypatch.setattr(MDDPipeline, "from_pretrained",
                        classmethod(lambda cls, *a, **k: loads.append(a) or real(cls, *a, **k)))  # fmt: skip
    lines: queue.Queue = queue.Queue()

    def send(msg: dict) -> threading.Event:
        handled = threading.Event()
        lines.put((json.dumps(msg).encode() + b"\n", handled))
        return handled

    out = _Lines()
    worker = Worker(out, tmp_path)
    serving = threading.Thread(target=worker.serve, args=(_feed(lines),), daemon=True)
    serving.start()
    send(_generate("warm", tiny_model, steps=2)).wait(5)
    assert out.until("warm")[-1]["event"] == "result"
    pipe = next(iter(pipeline_module._CACHE.values()))
    calls = []

    def cancel_during_step(module, args, output):
        calls.append(1)
        if len(calls) == 1:  # both guidance branches run in one batch: one forward per step
            assert send({"cmd": "cancel"}).wait(5)

    hook = pipe.denoiser.register_forward_hook(cancel_during_step)
    try:
        send(_generate("mid", tiny_model, steps=8))
        events = out.until("mid")
    finally:
        hook.remove()
    assert [e["event"] for e in events] == ["cancelled"] and len(calls) == 1  # step 1 ran, nothing after it
    send(_generate("again", tiny_model, steps=2, seed=1))
    assert out.until("again")[-1]["event"] == "result"
    assert len(loads) == 1  # one model folder, loaded once
    lines.put(None)  # end of stdin = shutdown
    serving.join(10)
    assert not serving.is_alive()


class _Lines:
    """A thread-safe text sink for ``Worker`` with a blocking reader of its events."""

    def __init__(self) -> None:
        self.events: queue.Queue = queue.Queue()

    def write(self, text: str) -> None:
        for line in text.splitlines():
            self.events.put(json.loads(line))

    def flush(self) -> None:
        pass

    def until(self, request_id: str) -> list[dict]:
        got = []
        while True:
            ev = self.events.get(timeout=30)
            if ev["event"] == "ready":
                continue
            got.append(ev)
            if ev.get("id") == request_id and ev["event"] in ("result", "error", "cancelled"):
                return got
