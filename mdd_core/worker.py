"""The generation worker the Blender add-on talks to (SPEC §13): JSON lines over stdin/stdout.

    python -m mdd_core.worker [--threads N]

Requests, one JSON object per line on stdin::

    {"id": "a1", "cmd": "generate", "model": "/path/to/pipeline" | null, "prompt": "a person walks",
     "length": 120, "samples": 3, "scale": 2.5 | null, "steps": 100 | null, "seed": 0 | null,
     "device": "cpu" | "cuda"}
    {"id": "t1", "cmd": "timeline", "model": ..., "segments": [["a person walks forward", 10], ["a person jumps", 5]],
     "samples": 2, "scale": ..., "steps": ..., "seed": ..., "overlap": 4 | null, "device": ...}
    {"cmd": "cancel"}            every request received so far (or {"cmd": "cancel", "id": "a1"}: that one)
    {"cmd": "shutdown"}          cancel what is pending, remove the results folder, exit 0 (end of stdin does the same)

Replies, one JSON object per line on stdout (``id`` echoes the request's)::

    {"event": "ready", "protocol": 2, "pid": ..., "mdd_version": ..., "torch": ..., "cuda": false}
    {"event": "progress", "id": "a1", "step": 3, "total": 100}
    {"event": "result", "id": "a1", "path": ".../result-0001.npz", "seed": 0, "samples": 3, "frames": 120}
    {"event": "result", "id": "t1", "path": ..., "seed": 0, "samples": 2, "frames": 300, "segments": 2, "windows": 3}
    {"event": "error", "id": "a1", "message": "one line"}
    {"event": "cancelled", "id": "a1"}

``model: null`` is the embedded default model (``assets/default_model``); ``length`` is in
frames; ``null`` scale/steps use the model's defaults; a ``null`` seed draws one (returned).
A result is a ``.npz`` in this worker's temporary folder holding ``joints`` (S, T, 22, 3),
``features`` (S, T, D), ``lengths`` (S,) and ``fps`` (a scalar).

A timeline (``mdd_core.timeline.generate_timeline``) takes ``segments`` as ``[prompt,
seconds]`` pairs (each at least 2 s and a multiple of 0.2 s) and ``overlap`` tokens fixed at
each window's start (``null``: the default, 4). Its progress counts the steps of all windows;
its result adds ``segment_starts`` and ``segment_ends`` (S frames, end exclusive, int64),
``prompts`` (unicode strings, one per segment) and ``seam_frames`` (the first new frame of
every window after the first), and ``lengths`` is the whole timeline for every sample.

The reader of a result deletes it; the folder and anything left in it go when the worker exits.

Requests run one at a time in order; stdin is read on a thread, so a cancel takes effect at
the next sampling step (or before the model loads). Pipelines are loaded once per (model
folder, device) and kept. Everything else the process prints (warnings, tqdm) goes to stderr:
stdout carries only the protocol.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import shutil
import sys
import tempfile
import threading
import traceback
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TextIO

import numpy as np

__all__ = ["PROTOCOL_VERSION", "Worker", "main"]

PROTOCOL_VERSION = 2  # 2: the timeline command
GENERATE_FIELDS = {"id", "cmd", "model", "prompt", "length", "samples", "scale", "steps", "seed", "device"}
TIMELINE_FIELDS = {"id", "cmd", "model", "segments", "samples", "scale", "steps", "seed", "overlap", "device"}
QUEUED_COMMANDS = ("generate", "timeline")
_SHUTDOWN = object()


def one_line(err: BaseException) -> str:
    """An exception as one line: its message, prefixed by its type when it is not a plain input error."""
    text = " ".join(str(err).split()) or type(err).__name__
    from mdd_core.errors import MDDError

    return text if isinstance(err, ValueError | MDDError | FileNotFoundError) else f"{type(err).__name__}: {text}"


class _Inbox:
    """Reads request lines (on a thread), queues generate/timeline requests, records cancels as they arrive."""

    def __init__(self, emit: Callable[[dict[str, Any]], None]) -> None:
        self.queue: queue.Queue = queue.Queue()
        self._emit = emit
        self._lock = threading.Lock()
        self._received = 0  # generate/timeline requests seen so far
        self._cancelled_upto = 0  # requests numbered <= this are cancelled
        self._cancelled_ids: set[str] = set()

    def cancelled(self, number: int, request_id: Any) -> bool:
        with self._lock:
            return number <= self._cancelled_upto or (request_id is not None and str(request_id) in self._cancelled_ids)

    def read(self, lines: Iterable[bytes]) -> None:
        for raw in lines:
            if raw.strip():
                self._take(raw)
        self._cancel_all()  # end of stdin: the client is gone
        self.queue.put(_SHUTDOWN)

    def _cancel_all(self) -> None:
        with self._lock:
            self._cancelled_upto = self._received

    def _take(self, raw: bytes) -> None:
        try:
            msg = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            self._emit({"event": "error", "id": None, "message": f"request is not a JSON line: {err}"})
            return
        if not isinstance(msg, dict):
            self._emit({"event": "error", "id": None, "message": f"request must be a JSON object, got {msg!r}"[:300]})
            return
        cmd = msg.get("cmd")
        if cmd in QUEUED_COMMANDS:
            with self._lock:
                self._received += 1
                number = self._received
            self.queue.put((number, msg))
        elif cmd == "cancel":
            if msg.get("id") is None:
                self._cancel_all()
            else:
                with self._lock:
                    self._cancelled_ids.add(str(msg["id"]))
        elif cmd == "shutdown":
            self._cancel_all()
            self.queue.put(_SHUTDOWN)
        else:
            expected = "'generate', 'timeline', 'cancel' or 'shutdown'"
            self._emit({"event": "error", "id": msg.get("id"), "message": f"cmd {cmd!r}: expected {expected}"})


class _Cancelled(Exception):
    pass


class Worker:
    """Serves requests from ``stdin`` (bytes lines) and writes replies to ``out`` until shutdown."""

    def __init__(self, out: TextIO, results_dir: Path) -> None:
        self._out = out
        self._out_lock = threading.Lock()
        self.results_dir = Path(results_dir)
        self._pipelines: dict[tuple[str, str], Any] = {}
        self._results = 0

    def emit(self, event: dict[str, Any]) -> None:
        line = json.dumps(event) + "\n"
        with self._out_lock:
            self._out.write(line)
            self._out.flush()

    def serve(self, stdin: Iterable[bytes]) -> None:
        import torch

        from mdd_core import __version__

        inbox = _Inbox(self.emit)
        threading.Thread(target=inbox.read, args=(stdin,), name="mdd-worker-stdin", daemon=True).start()
        self.emit({"event": "ready", "protocol": PROTOCOL_VERSION, "pid": os.getpid(), "mdd_version": __version__,
                   "torch": torch.__version__, "cuda": bool(torch.cuda.is_available())})  # fmt: skip
        while True:
            item = inbox.queue.get()
            if item is _SHUTDOWN:
                return
            number, msg = item
            request_id = msg.get("id")
            run = self._timeline if msg.get("cmd") == "timeline" else self._generate
            try:
                run(msg, lambda n=number, i=request_id: inbox.cancelled(n, i))
            except _Cancelled:
                self.emit({"event": "cancelled", "id": request_id})
            except Exception as err:  # one line to the client, the traceback to stderr
                if not isinstance(err, ValueError | FileNotFoundError):
                    traceback.print_exc(file=sys.stderr)
                self.emit({"event": "error", "id": request_id, "message": one_line(err)})

    # -- one request --------------------------------------------------------------------

    def _prepare(self, msg: dict[str, Any], fields: set[str], required: tuple[str, ...], what: str,
                 is_cancelled: Callable[[], bool]) -> tuple[Any, Callable[[int, int], bool]]:  # fmt: skip
        """Check the request's fields, load its pipeline; returns it and the progress callback."""
        unknown = sorted(set(msg) - fields)
        if unknown:
            raise ValueError(f"{msg.get('cmd')}: unknown fields {unknown}; expected {sorted(fields)}")
        if any(key not in msg for key in required):
            raise ValueError(f"{msg.get('cmd')}: {what} required")
        if is_cancelled():
            raise _Cancelled
        pipe = self._pipeline(msg.get("model"), msg.get("device") or "cpu")
        if is_cancelled():
            raise _Cancelled
        request_id = msg.get("id")

        def progress(step: int, total: int) -> bool:
            if is_cancelled():
                return False
            self.emit({"event": "progress", "id": request_id, "step": step, "total": total})
            return True

        return pipe, progress

    def _generate(self, msg: dict[str, Any], is_cancelled: Callable[[], bool]) -> None:
        from mdd_core.pipeline import GenerationCancelled

        pipe, progress = self._prepare(msg, GENERATE_FIELDS, ("prompt", "length"),
                                       "'prompt' and 'length' (frames) are", is_cancelled)  # fmt: skip
        try:
            out = pipe(msg["prompt"], msg["length"], samples=msg.get("samples", 1), scale=msg.get("scale"),
                       steps=msg.get("steps"), seed=msg.get("seed"), callback=progress)  # fmt: skip
        except GenerationCancelled:
            raise _Cancelled from None
        path = self._save(joints=out.joints, features=out.features, lengths=out.lengths, fps=np.float32(out.fps))
        self.emit({"event": "result", "id": msg.get("id"), "path": str(path), "seed": out.seed,
                   "samples": len(out), "frames": int(out.lengths.max())})  # fmt: skip

    def _timeline(self, msg: dict[str, Any], is_cancelled: Callable[[], bool]) -> None:
        from mdd_core.pipeline import GenerationCancelled
        from mdd_core.timeline import DEFAULT_OVERLAP_TOKENS, generate_timeline

        segments = msg.get("segments")
        if "segments" in msg and not isinstance(segments, list):
            raise ValueError(f"timeline: segments must be a list of [prompt, seconds], got {segments!r}"[:300])
        pipe, progress = self._prepare(msg, TIMELINE_FIELDS, ("segments",),
                                       "'segments' ([[prompt, seconds], ...]) is", is_cancelled)  # fmt: skip
        overlap = msg.get("overlap")
        try:
            out = generate_timeline(pipe, segments, samples=msg.get("samples", 1), scale=msg.get("scale"),
                                    steps=msg.get("steps"), seed=msg.get("seed"), callback=progress,
                                    overlap_tokens=DEFAULT_OVERLAP_TOKENS if overlap is None else overlap)  # fmt: skip
        except GenerationCancelled:
            raise _Cancelled from None
        n = len(out)
        path = self._save(joints=out.joints, features=out.features, lengths=np.full(n, out.total_frames, np.int64),
                          fps=np.float32(out.fps), segment_starts=np.array(out.segment_starts, np.int64),
                          segment_ends=np.array([s.end_frame for s in out.segments], np.int64),
                          prompts=np.array([s.prompt for s in out.segments], dtype=np.str_),
                          seam_frames=np.array(out.seam_frames, np.int64))  # fmt: skip
        self.emit({"event": "result", "id": msg.get("id"), "path": str(path), "seed": out.seed, "samples": n,
                   "frames": out.total_frames, "segments": len(out.segments), "windows": len(out.windows)})  # fmt: skip

    def _pipeline(self, model: Any, device: Any) -> Any:
        import torch

        from mdd_core.errors import CheckpointError
        from mdd_core.generate import DEFAULT_MODEL
        from mdd_core.pipeline import MDDPipeline

        if model is not None and not isinstance(model, str):
            raise ValueError(f"model must be a folder path or null, got {model!r}")
        folder = Path(model).expanduser() if model else DEFAULT_MODEL
        if not isinstance(device, str):
            raise ValueError(f"device must be 'cpu' or 'cuda', got {device!r}")
        device = "cuda" if device.lower() in ("gpu", "cuda") else device.lower()
        try:
            dev = torch.device(device)
        except (RuntimeError, ValueError):
            raise ValueError(f"device {device!r}: expected 'cpu', 'cuda' or 'cuda:N'") from None
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"device {device!r}: this Python's torch {torch.__version__} sees no CUDA GPU; use 'cpu'")
        key = (str(folder.resolve()), str(dev))
        if key not in self._pipelines:
            if not model and not (folder / "model_index.json").is_file():
                raise CheckpointError(f"{folder}: the default model is not installed; give a model folder "
                                      "(the add-on's preferences: Model folder)")  # fmt: skip
            pipe = MDDPipeline.from_pretrained(folder, device=dev)
            pipe.set_progress_bar_config(disable=True)
            self._pipelines[key] = pipe
        return self._pipelines[key]

    def _save(self, **arrays: np.ndarray) -> Path:
        """The arrays as ``result-NNNN.npz`` in the results folder (written to a temporary name, then renamed)."""
        self._results += 1
        path = self.results_dir / f"result-{self._results:04d}.npz"
        fd, tmp = tempfile.mkstemp(prefix=".result-", suffix=".npz", dir=self.results_dir)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mdd_core.worker", description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    args = parser.parse_args(argv)
    # The protocol keeps the real stdout; everything else written to fd 1 (print, C libraries) goes to stderr.
    protocol = os.fdopen(os.dup(1), "w", encoding="utf-8", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    try:
        import torch  # noqa: F401  (fails here, reported as one line, if this Python cannot run the model)

        import mdd_core.pipeline  # noqa: F401
    except ImportError as err:
        protocol.write(json.dumps({"event": "error", "id": None,
                                   "message": f"{sys.executable} cannot run the model: {err}"}) + "\n")  # fmt: skip
        protocol.flush()
        return 1
    if args.threads:
        torch.set_num_threads(args.threads)
    results = Path(tempfile.mkdtemp(prefix="mdd-worker-"))
    try:
        Worker(protocol, results).serve(sys.stdin.buffer)
    finally:
        shutil.rmtree(results, ignore_errors=True)
    return 0


if __name__ == "__main__":
    code = main()
    sys.stderr.flush()
    # The stdin thread may still sit in a read: a normal interpreter exit could abort on its buffer lock.
    os._exit(code)
