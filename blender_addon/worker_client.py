"""The add-on's side of the worker protocol (``mdd_core.worker``, SPEC §13). No ``bpy`` here.

``WorkerClient`` runs ``<python> -m mdd_core.worker`` and turns its stdout into a queue of
events (a reader thread; ``bpy`` is never touched off the main thread). ``GenerationJob``
is one ``GenerationRequest`` (a prompt or a timeline) or one ``EditRequest`` (an edit or an extension
of a sample: the protocol's ``edit`` command, its clip written as a ``.npy`` file into a folder of the
client's named after the worker's pid, removed with the job) on a worker, advanced either by ``poll()``
from a modal operator's timer (never blocks) or by ``wait()`` (blocking, for background mode). A
worker is kept alive between requests (``shared_worker``) so the model stays loaded. A worker that
goes silent (no event for ``PING_AFTER`` s and no answer to a ping within ``DEAD_AFTER`` s more) is
killed and the job fails with one line; the next request starts a fresh worker.
"""

from __future__ import annotations

import collections
import json
import os
import queue
import shutil
import subprocess
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mdd_core.edit_plan import EditRequest
from mdd_core.errors import GenerationCancelled
from mdd_core.request import GenerationRequest

from .retarget_math import contacts_from_features

__all__ = ["WorkerError", "GenerationCancelled", "WorkerClient", "GenerationJob", "Generated", "shared_worker",
           "close_workers"]  # fmt: skip

_EOF = object()
TERMINAL = ("done", "failed", "cancelled")
PING_AFTER = 5.0  # seconds without any event before the job asks the worker whether it is still there
DEAD_AFTER = 10.0  # seconds a ping may go unanswered: the worker's reader answers at once even mid-generation
WORKER_PREFIX = "mdd-worker-"  # mdd_core.worker.RESULTS_PREFIX: a worker removes such folders of dead pids at start


class Generated(NamedTuple):
    """A generation's result as the keyer takes it: ``joints`` (S, T, 22, 3) and, when the model made the whole
    motion, its own foot ``contacts`` (S, T, 4) bool [L ankle, L toe, R ankle, R toe] (``contacts_from_features``);
    None for an edit (no features), whose foot lock finds the contacts in the motion."""

    joints: np.ndarray
    contacts: np.ndarray | None = None


class WorkerError(RuntimeError):
    """The worker could not start, died, or answered an error."""


class WorkerClient:
    """One ``python -m mdd_core.worker`` process: send requests, read events."""

    def __init__(self, python: str, *, env: Mapping[str, str] | None = None, cwd: str | None = None,
                 threads: int | None = None) -> None:  # fmt: skip
        if not python or not Path(python).is_file():
            raise WorkerError(f"Worker Python {python!r}: no such file (set it to a Python with mdd-motion installed)")
        self.python = python
        cmd = [python, "-m", "mdd_core.worker"] + (["--threads", str(threads)] if threads else [])
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                         env=dict(env) if env is not None else None, cwd=cwd)  # fmt: skip
        except OSError as err:
            raise WorkerError(f"Worker Python {python!r}: cannot start it: {err}") from None
        self.events: queue.Queue = queue.Queue()
        self.stderr_tail: collections.deque[str] = collections.deque(maxlen=40)
        self.ready: dict[str, Any] | None = None
        self._send_lock = threading.Lock()
        self._inputs: Path | None = None
        threading.Thread(target=self._pump_stdout, daemon=True, name="mdd-worker-out").start()
        threading.Thread(target=self._pump_stderr, daemon=True, name="mdd-worker-err").start()

    def _pump_stdout(self) -> None:
        for raw in self.proc.stdout:
            try:
                event = json.loads(raw)
            except ValueError:
                self.stderr_tail.append(raw.decode("utf-8", "replace").rstrip())
                continue
            if isinstance(event, dict):
                if event.get("event") == "ready":
                    self.ready = event
                self.events.put(event)
        self.events.put(_EOF)

    def _pump_stderr(self) -> None:
        for raw in self.proc.stderr:
            self.stderr_tail.append(raw.decode("utf-8", "replace").rstrip())

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def exit_message(self) -> str:
        """Why the worker is gone, with the last thing it wrote to stderr."""
        try:
            code = self.proc.wait(timeout=2)
        except subprocess.TimeoutExpired:
            code = None
        last = next((line for line in reversed(self.stderr_tail) if line.strip()), "")
        status = f"exited with code {code}" if code is not None else "stopped answering"
        hint = "" if self.ready is not None else " (the Worker Python needs mdd_core and torch: pip install " \
                                                  "mdd-motion into it)"
        return f"the worker ({self.python} -m mdd_core.worker) {status}" + (f": {last}" if last else "") + hint

    def send(self, message: dict[str, Any]) -> None:
        line = (json.dumps(message) + "\n").encode("utf-8")
        with self._send_lock:
            try:
                self.proc.stdin.write(line)
                self.proc.stdin.flush()
            except (BrokenPipeError, OSError, ValueError):
                raise WorkerError(self.exit_message()) from None

    def next_event(self, timeout: float = 0.0) -> dict[str, Any] | None:
        """The next event, waiting up to ``timeout`` s; None if none came. WorkerError once the worker is gone."""
        try:
            event = self.events.get(timeout=timeout) if timeout > 0 else self.events.get_nowait()
        except queue.Empty:
            return None
        if event is _EOF:
            self.events.put(_EOF)  # stays gone for every later caller
            raise WorkerError(self.exit_message())
        return event

    def input_path(self, name: str) -> Path:
        """Where to write a file for this worker to read: a folder ``mdd-worker-<pid>-in-*`` of the temporary
        folder, made on first use, removed when this client ends the worker (or, should Blender die first, by the
        next worker's start, as the results folders of workers that are gone)."""
        if self._inputs is None or not self._inputs.is_dir():
            self._inputs = Path(tempfile.mkdtemp(prefix=f"{WORKER_PREFIX}{self.proc.pid}-in-"))
        return self._inputs / name

    def _remove_inputs(self) -> None:
        if self._inputs is not None:
            shutil.rmtree(self._inputs, ignore_errors=True)
            self._inputs = None

    def kill(self) -> None:
        if self.alive:
            self.proc.kill()
        self.proc.wait()
        self._remove_inputs()

    def close(self, timeout: float = 5.0) -> None:
        """Ask the worker to shut down; kill it if it does not within ``timeout`` s."""
        if self.alive:
            try:
                self.send({"cmd": "shutdown"})
                self.proc.stdin.close()
                self.proc.wait(timeout=timeout)
            except (WorkerError, OSError, subprocess.TimeoutExpired):
                self.kill()
        for stream in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            try:
                stream.close()
            except OSError:
                pass
        self._remove_inputs()


_WORKERS: dict[tuple[str, tuple[tuple[str, str], ...]], WorkerClient] = {}


def shared_worker(python: str, env: Mapping[str, str] | None = None, threads: int | None = None) -> WorkerClient:
    """A running worker for this Python and environment, started on first use and kept (the model stays loaded)."""
    key = (python, tuple(sorted((env or {}).items())))
    client = _WORKERS.get(key)
    if client is None or not client.alive:
        full = dict(os.environ, HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1")
        full.update(env or {})
        client = _WORKERS[key] = WorkerClient(python, env=full, threads=threads)
    return client


def close_workers() -> None:
    """Shut every shared worker down (on unregister)."""
    while _WORKERS:
        _WORKERS.popitem()[1].close()


class GenerationJob:
    """One request on a worker. States: starting -> loading -> running -> done | failed | cancelled.

    The result carries, besides ``joints``, where each segment starts and ends, its prompts and the
    window seams (one segment for a single prompt). An ``EditRequest`` is sent as the ``edit`` command, its
    clip as a ``.npy`` file (``WorkerClient.input_path``) that goes when the job ends; its result also has
    ``generated``, the frames the model made. ``contacts`` are the model's foot contacts, read from a generation's
    ``features`` (None for an edit); ``result`` is both, as the keyer takes them.
    """

    def __init__(self, client: WorkerClient, request: GenerationRequest | EditRequest, *, model: str | None = None,
                 device: str = "cpu", cancel_grace: float = 5.0, ping_after: float = PING_AFTER,
                 dead_after: float = DEAD_AFTER) -> None:  # fmt: skip
        self.request = request
        self.segment_starts: list[int] = []
        self.segment_ends: list[int] = []
        self.prompts: list[str] = []
        self.seam_frames: list[int] = []
        self.generated: tuple[int, int] | None = None
        self._ping_after, self._dead_after = ping_after, dead_after
        self._input: Path | None = None
        message: dict[str, Any] = {"cmd": "generate", "model": model, "device": device, "request": request.to_json()}
        if isinstance(request, EditRequest):
            self._input = client.input_path(f"edit-{uuid.uuid4().hex[:12]}.npy")
            np.save(self._input, request.joints, allow_pickle=False)
            message.update(cmd="edit", joints=str(self._input))
        self._start(client, message, request.steps or 0, cancel_grace)

    def _start(self, client: WorkerClient, request: dict[str, Any], total: int, cancel_grace: float) -> None:
        self.client = client
        self.id = uuid.uuid4().hex[:12]
        self.state = "starting" if client.ready is None else "loading"
        self.step, self.total = 0, total
        self.joints: np.ndarray | None = None
        self.contacts: np.ndarray | None = None
        self.seed: int | None = None
        self.error: str | None = None
        self.cancel_requested = False
        self._cancel_grace = cancel_grace
        self._kill_at = 0.0
        self.started = self._heard = time.monotonic()
        self._pinged: float | None = None
        try:
            client.send({"id": self.id, **request})
        except WorkerError as err:
            self._end("failed", str(err))

    @property
    def finished(self) -> bool:
        return self.state in TERMINAL

    @property
    def progress(self) -> float:
        """0..1: the share of sampling steps done."""
        return 1.0 if self.state == "done" else (self.step / self.total if self.total else 0.0)

    @property
    def status_text(self) -> str:
        if self.cancel_requested and not self.finished:
            return "MDD: cancelling..."
        return {
            "starting": "MDD: starting the worker... (Esc to cancel)",
            "loading": "MDD: loading the model... (Esc to cancel)",
            "running": f"MDD: generating, step {self.step}/{self.total} (Esc to cancel)",
            "done": "MDD: done",
            "failed": f"MDD: failed: {self.error}",
            "cancelled": "MDD: cancelled",
        }[self.state]

    def _end(self, state: str, error: str | None = None) -> None:
        self.state, self.error = state, error
        if self._input is not None:  # the worker has read the clip, or never will
            self._input.unlink(missing_ok=True)
            self._input = None

    def cancel(self) -> None:
        """Ask the worker to stop at its next step; it is killed if it has not stopped ``cancel_grace`` s later."""
        if self.finished or self.cancel_requested:
            return
        self.cancel_requested = True
        self._kill_at = time.monotonic() + self._cancel_grace
        try:
            self.client.send({"cmd": "cancel", "id": self.id})
        except WorkerError:
            self._end("cancelled")

    def poll(self, timeout: float = 0.0) -> str:
        """Handle every event that has arrived (waiting up to ``timeout`` s for the first); returns the state."""
        while not self.finished:
            try:
                event = self.client.next_event(timeout)
            except WorkerError as err:
                self._end("cancelled" if self.cancel_requested else "failed", str(err))
                break
            if event is None:
                break
            timeout = 0.0
            self._heard, self._pinged = time.monotonic(), None
            self._handle(event)
        now = time.monotonic()
        if not self.finished and self.cancel_requested and now >= self._kill_at:
            self.client.kill()  # it did not stop in time: stop it the hard way
            self._end("cancelled")
        elif not self.finished and self._pinged is not None and now - self._pinged > self._dead_after:
            self.client.kill()  # its reader no longer answers: the next request starts a fresh worker
            self._end("failed", f"the worker ({self.client.python}) stopped answering (no reply to a ping in "
                                f"{self._dead_after:g} s); it was stopped, and the next Generate starts a new one")
        elif not self.finished and self._pinged is None and now - self._heard > self._ping_after:
            self._pinged = now
            try:
                self.client.send({"cmd": "ping", "id": self.id})
            except WorkerError as err:
                self._end("cancelled" if self.cancel_requested else "failed", str(err))
        return self.state

    def _handle(self, event: dict[str, Any]) -> None:
        kind, ours = event.get("event"), event.get("id") == self.id
        if kind == "ready":
            self.state = "loading"
        elif kind == "error" and (ours or event.get("id") is None):
            self._end("cancelled" if self.cancel_requested else "failed", str(event.get("message")))
        elif not ours:
            if kind == "result":  # a stale result (an earlier job's): nobody will read it
                Path(event["path"]).unlink(missing_ok=True)
        elif kind == "progress":
            self.state, self.step, self.total = "running", int(event["step"]), int(event["total"])
        elif kind == "cancelled":
            self._end("cancelled")
        elif kind == "result":
            self._take_result(event)

    def _take_result(self, event: dict[str, Any]) -> None:
        path = Path(event["path"])
        try:
            if self.cancel_requested:  # it finished before the cancel arrived: still cancelled for the user
                self._end("cancelled")
                return
            with np.load(path, allow_pickle=False) as data:
                self._read(data)
            self.seed = event.get("seed")
            self._end("done")
        except (OSError, KeyError, ValueError) as err:
            self._end("failed", f"result {path}: {err}")
        finally:
            path.unlink(missing_ok=True)

    def _read(self, data: Any) -> None:
        """Take what this job needs from the result's arrays (``KeyError`` for a missing one)."""
        self.joints = np.array(data["joints"])
        if "features" in data.files:  # a generation's (an edit's result has none)
            self.contacts = contacts_from_features(data["features"], self.joints.shape[1])
        self.segment_starts = [int(f) for f in data["segment_starts"]]
        self.segment_ends = [int(f) for f in data["segment_ends"]]
        self.prompts = [str(p) for p in data["prompts"]]
        self.seam_frames = [int(f) for f in data["seam_frames"]]
        if "generated" in data.files:
            self.generated = tuple(int(f) for f in data["generated"])

    @property
    def result(self) -> Generated | None:
        """The joints and the model's contacts once done, else None."""
        return None if self.joints is None else Generated(self.joints, self.contacts)

    def wait(self, callback: Callable[[int, int], object] | None = None, timeout: float | None = None) -> np.ndarray:
        """Block until the end; ``callback(step, total)`` on progress (False cancels). Returns the joints."""
        deadline = None if timeout is None else time.monotonic() + timeout
        seen = 0
        while not self.finished:
            self.poll(0.1)
            if callback is not None and self.step > seen:
                seen = self.step
                if callback(self.step, self.total) is False:
                    self.cancel()
            if deadline is not None and time.monotonic() > deadline and not self.finished:
                self.client.kill()
                self._end("failed", f"{self.client.python} -m mdd_core.worker: no result after {timeout:g} s")
        if self.state == "cancelled":
            raise GenerationCancelled(f"generation cancelled{f' at step {self.step}' if self.step else ''}")
        if self.state == "failed":
            raise WorkerError(self.error)
        return self.joints
