"""The generation worker the Blender add-on talks to (SPEC §13): JSON lines over stdin/stdout.

    python -m mdd_core.worker [--threads N]

Requests, one JSON object per line on stdin::

    {"id": "a1", "cmd": "generate", "model": "/path/to/pipeline" | null, "device": "cpu" | "cuda",
     "request": {"segments": [["a person walks", 120]], "samples": 3, "scale": 2.5 | null,
                 "steps": 100 | null, "seed": 0 | null, "overlap": 4 | null, "guidance": null}}
    {"id": "e1", "cmd": "edit", "model": ..., "device": ..., "joints": "/tmp/mdd-worker-<pid>-in-.../clip.npy",
     "request": {"kind": "edit", "prompt": "a person jumps", "begin": 40, "end": 100, "new_frames": 0,
                 "samples": 1, "scale": null, "steps": null, "seed": 0, "guidance": null, "source": "walk [0]"}}
    {"cmd": "cancel"}            every request received so far (or {"cmd": "cancel", "id": "a1"}: that one)
    {"cmd": "ping", "id": ...}   answered at once with {"event": "pong"} (the client's liveness check)
    {"cmd": "shutdown"}          cancel what is pending, remove the results folder, exit 0 (end of stdin does the same)

``request`` is a ``mdd_core.request.GenerationRequest`` as ``to_json`` writes it: segments of
``[prompt, frames]`` end to end (one segment for one prompt; frames at the model's fps, at least its
minimum and a whole number of tokens); ``null`` scale/steps/overlap/guidance use the model's defaults;
a ``null`` seed draws one (returned). ``model: null`` is the embedded default model.

``edit`` regenerates frames ``begin .. end`` (end exclusive, -1 the clip's end) of a clip (kind "edit"), or
adds ``new_frames`` after it (kind "extend"), from the prompt: ``mdd_core.editing.run_edit`` on a
``mdd_core.edit_plan.EditRequest``. ``joints`` is the path of a ``.npy`` file (T, 22, 3) float32 the client
wrote and owns (read without unpickling, never changed): a clip may be a long timeline, more than a JSON
line holds, and the file keeps the floats exact. The client puts it in a folder named after the worker's pid
(``mdd-worker-<pid>-in-*``), so that it goes with the worker's stale results folders (below).

Replies, one JSON object per line on stdout (``id`` echoes the request's)::

    {"event": "ready", "protocol": 4, "pid": ..., "mdd_version": ..., "torch": ..., "cuda": false}
    {"event": "progress", "id": "a1", "step": 3, "total": 100}
    {"event": "result", "id": "a1", "path": ".../result-0001.npz", "seed": 0, "samples": 3, "frames": 120,
     "segments": 1, "windows": 1}
    {"event": "error", "id": "a1", "message": "one line"}
    {"event": "cancelled", "id": "a1"}

A result is a ``.npz`` in this worker's temporary folder holding ``joints`` (S, T, 22, 3), ``features``
(S, T, D), ``lengths`` (S,), ``fps`` (a scalar), ``segment_starts`` and ``segment_ends`` (frames, end
exclusive), ``prompts`` (one per segment) and ``seam_frames`` (the first new frame of every window after
the first). An edit's result has the same arrays but ``features``, and also ``generated`` (the first and
the end frame the model made; every other frame is the clip's own, see ``mdd_core.editing``); its
``seam_frames`` are those borders, and its reply adds ``kind`` and ``generated``. Progress counts the
steps of all windows. The reader of a result deletes it; the folder and
anything left in it go when the worker exits, is terminated (SIGTERM, SIGHUP) or, after a SIGKILL, when the
next worker starts (it removes folders of workers that are no longer running).

Hostile input cannot stop the worker: a line longer than ``MAX_LINE_BYTES`` is refused unread, any
failure to parse or run one request is one error reply, and end of stdin always ends the process.
Requests run one at a time in order; stdin is read on a thread, so a cancel takes effect at the next
sampling step (or before the model loads). Pipelines are loaded once per (model folder, device) and kept
(``mdd_core.pipeline.cached_pipeline``). Everything else the process prints (warnings, tqdm) goes to
stderr: stdout carries only the protocol.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import shutil
import signal
import sys
import tempfile
import threading
import traceback
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from mdd_core.errors import GenerationCancelled

__all__ = ["PROTOCOL_VERSION", "Worker", "main"]

PROTOCOL_VERSION = 4  # 3: one generate command carrying a GenerationRequest; 4: the edit command
GENERATE_FIELDS = {"id", "cmd", "model", "device", "request"}
EDIT_FIELDS = GENERATE_FIELDS | {"joints"}
QUEUED = ("generate", "edit")  # commands run in order, one at a time
MAX_LINE_BYTES = 1 << 20  # a request is a few hundred bytes; a 600 s timeline of long prompts stays far below
MAX_MESSAGE_CHARS = 300
RESULTS_PREFIX = "mdd-worker-"
_SHUTDOWN = object()


def one_line(err: BaseException) -> str:
    """An exception as one line: its message, prefixed by its type when it is not a plain input error."""
    text = " ".join(str(err).split()) or type(err).__name__
    from mdd_core.errors import MDDError

    text = text if isinstance(err, ValueError | MDDError | FileNotFoundError) else f"{type(err).__name__}: {text}"
    return text if len(text) <= MAX_MESSAGE_CHARS else text[: MAX_MESSAGE_CHARS - 3] + "..."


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
        try:
            for raw in lines:
                if raw.strip():
                    try:
                        self._take(raw)
                    except Exception as err:  # noqa: BLE001 - no line may stop the reader
                        self._emit({"event": "error", "id": None, "message": f"request refused: {one_line(err)}"})
        finally:
            self._cancel_all()  # end of stdin (or a broken stream): the client is gone
            self.queue.put(_SHUTDOWN)

    def _cancel_all(self) -> None:
        with self._lock:
            self._cancelled_upto = self._received

    def _take(self, raw: bytes) -> None:
        if len(raw) > MAX_LINE_BYTES:
            self._emit({"event": "error", "id": None,
                        "message": f"request line of {len(raw)} bytes refused (at most {MAX_LINE_BYTES})"})
            return
        try:
            msg = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
            self._emit({"event": "error", "id": None, "message": f"request is not a JSON line: {one_line(err)}"})
            return
        if not isinstance(msg, dict):
            self._emit({"event": "error", "id": None, "message": f"request must be a JSON object, got {msg!r}"[:300]})
            return
        cmd = msg.get("cmd")
        if not isinstance(msg.get("id"), str | int | type(None)):
            self._emit({"event": "error", "id": None, "message": "id must be a string, a number or null"})
            return
        if cmd in QUEUED:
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
        elif cmd == "ping":
            self._emit({"event": "pong", "id": msg.get("id")})
        elif cmd == "shutdown":
            self._cancel_all()
            self.queue.put(_SHUTDOWN)
        else:
            expected = "'generate', 'edit', 'cancel', 'ping' or 'shutdown'"
            self._emit({"event": "error", "id": msg.get("id"),
                        "message": f"cmd {cmd!r}: expected {expected}"[:MAX_MESSAGE_CHARS]})


class Worker:
    """Serves requests from ``stdin`` (bytes lines) and writes replies to ``out`` until shutdown."""

    def __init__(self, out: TextIO, results_dir: Path) -> None:
        self._out = out
        self._out_lock = threading.Lock()
        self.results_dir = Path(results_dir)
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
            try:
                run = self._edit if msg.get("cmd") == "edit" else self._generate
                run(msg, lambda n=number, i=request_id: inbox.cancelled(n, i))
            except GenerationCancelled:
                self.emit({"event": "cancelled", "id": request_id})
            except Exception as err:  # one line to the client, the traceback to stderr
                from mdd_core.errors import MDDError

                if not isinstance(err, ValueError | FileNotFoundError | MDDError):
                    traceback.print_exc(file=sys.stderr)
                self.emit({"event": "error", "id": request_id, "message": one_line(err)})

    # -- one request --------------------------------------------------------------------

    def _generate(self, msg: dict[str, Any], is_cancelled: Callable[[], bool]) -> None:
        from mdd_core.request import GenerationRequest
        from mdd_core.timeline import run_request

        unknown = sorted(set(msg) - GENERATE_FIELDS)
        if unknown:
            raise ValueError(f"generate: unknown fields {unknown}; expected {sorted(GENERATE_FIELDS)}")
        if not isinstance(msg.get("request"), dict):
            raise ValueError("generate: 'request' (a GenerationRequest as JSON: segments, samples, ...) is required")
        request = GenerationRequest.from_json(msg["request"])
        out = self._on_pipeline(msg, is_cancelled, lambda pipe, progress: run_request(pipe, request, progress))
        request_id = msg.get("id")
        n = len(out)
        path = self._save(joints=out.joints, features=out.features, lengths=np.full(n, out.total_frames, np.int64),
                          fps=np.float32(out.fps), segment_starts=np.array(out.segment_starts, np.int64),
                          segment_ends=np.array([s.end_frame for s in out.segments], np.int64),
                          prompts=np.array([s.prompt for s in out.segments], dtype=np.str_),
                          seam_frames=np.array(out.seam_frames, np.int64))  # fmt: skip
        self.emit({"event": "result", "id": request_id, "path": str(path), "seed": out.seed, "samples": n,
                   "frames": out.total_frames, "segments": len(out.segments), "windows": len(out.windows)})  # fmt: skip

    def _on_pipeline(self, msg: dict[str, Any], is_cancelled: Callable[[], bool],
                     run: Callable[[Any, Callable[[int, int], bool]], Any]) -> Any:
        """``run(pipe, progress)`` on the cached pipeline of ``msg``'s model and device, emitting progress
        events; a cancel before or while the model loads, or at any step, raises GenerationCancelled."""
        from mdd_core.pipeline import cached_pipeline

        if is_cancelled():
            raise GenerationCancelled(f"request {msg.get('id')!r} cancelled")
        pipe = cached_pipeline(msg.get("model"), msg.get("device") or "cpu")
        if is_cancelled():
            raise GenerationCancelled(f"request {msg.get('id')!r} cancelled")
        request_id = msg.get("id")

        def progress(step: int, total: int) -> bool:
            if is_cancelled():
                return False
            self.emit({"event": "progress", "id": request_id, "step": step, "total": total})
            return True

        return run(pipe, progress)

    def _edit(self, msg: dict[str, Any], is_cancelled: Callable[[], bool]) -> None:
        from mdd_core.edit_plan import EditRequest
        from mdd_core.editing import read_motion, run_edit

        unknown = sorted(set(msg) - EDIT_FIELDS)
        if unknown:
            raise ValueError(f"edit: unknown fields {unknown}; expected {sorted(EDIT_FIELDS)}")
        path = msg.get("joints")
        if not isinstance(path, str) or not path.lower().endswith(".npy"):
            raise ValueError("edit: 'joints' (the path of a .npy file of joints (T, 22, 3)) is required")
        request = EditRequest.from_json(msg.get("request"), read_motion(path))
        out = self._on_pipeline(msg, is_cancelled, lambda pipe, progress: run_edit(pipe, request, callback=progress))
        request_id = msg.get("id")
        n, frames = len(out), out.total_frames
        segment = out.segments[0]
        path = self._save(joints=out.joints, lengths=np.full(n, frames, np.int64), fps=np.float32(out.fps),
                          segment_starts=np.array([0], np.int64), segment_ends=np.array([frames], np.int64),
                          prompts=np.array([segment.prompt], dtype=np.str_),
                          seam_frames=np.array(out.seam_frames, np.int64),
                          generated=np.array(out.generated, np.int64))  # fmt: skip
        self.emit({"event": "result", "id": request_id, "path": str(path), "seed": out.seed, "samples": n,
                   "frames": frames, "segments": 1, "windows": 1, "kind": out.kind,
                   "generated": [int(f) for f in out.generated]})  # fmt: skip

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
    remove_stale_results()
    results = Path(tempfile.mkdtemp(prefix=f"{RESULTS_PREFIX}{os.getpid()}-"))

    def terminated(signum: int, _frame: Any) -> None:
        shutil.rmtree(results, ignore_errors=True)
        os._exit(128 + signum)

    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, terminated)
    try:
        Worker(protocol, results).serve(bounded_lines(sys.stdin.buffer))
    finally:
        shutil.rmtree(results, ignore_errors=True)
    return 0


def bounded_lines(stream: Any, limit: int = MAX_LINE_BYTES) -> Iterable[bytes]:
    """Lines of a binary stream, never holding more than ``limit`` + 1 bytes of one: the rest of an overlong
    line is read and dropped, and the line is passed on cut (the reader refuses it by its length)."""
    while True:
        line = stream.readline(limit + 1)
        if not line:
            return
        if len(line) > limit and not line.endswith(b"\n"):
            while True:  # skip to the end of this line
                rest = stream.readline(limit + 1)
                if not rest or rest.endswith(b"\n"):
                    break
        yield line


def remove_stale_results(root: str | None = None) -> list[Path]:
    """Remove the results folders of workers that are gone (killed with SIGKILL): ``mdd-worker-<pid>-*``
    whose process no longer exists. Returns what was removed."""
    removed = []
    for folder in Path(root or tempfile.gettempdir()).glob(f"{RESULTS_PREFIX}*-*"):
        pid = folder.name[len(RESULTS_PREFIX):].split("-", 1)[0]
        if not folder.is_dir() or not pid.isascii() or not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
            continue  # still running
        except ProcessLookupError:
            pass
        except (PermissionError, OverflowError):
            continue  # another user's process, or not a pid
        shutil.rmtree(folder, ignore_errors=True)
        removed.append(folder)
    return removed


if __name__ == "__main__":
    code = main()
    sys.stderr.flush()
    # The stdin thread may still sit in a read: a normal interpreter exit could abort on its buffer lock.
    os._exit(code)
