"""The Generate operator's life between ``invoke()`` and its end (BLENDER.md §10), as a plain object.

``ModalGeneration.step(context, event_type)`` is what the operator's ``modal()`` returns:
TIMER events drain the worker's events into Blender's progress bar and status text, Esc
(or the panel's Cancel button, ``cancel()``) stops the worker, and when the result is in,
``on_done(context, result)`` keys it (``worker_client.Generated``: the joints and the model's contacts).
Nothing touches ``bpy.data`` before that, and keying undoes itself on failure, so a failed or cancelled
generation leaves the scene as it was.

Kept apart from the operator class because Blender cannot run modal operators headless
(``INVOKE_DEFAULT`` calls ``execute()`` in background mode): tests drive this object with
the same event sequence Blender would send.
"""

from __future__ import annotations

import traceback
from collections.abc import Callable

import bpy

from .worker_client import Generated, GenerationJob

__all__ = ["ModalGeneration", "BlenderProgress", "active", "TIMER_STEP"]

TIMER_STEP = 0.1  # seconds between TIMER events while generating
_ACTIVE: list[ModalGeneration] = []  # at most one generation runs at a time


def active() -> ModalGeneration | None:
    """The generation in progress (for the panel and the Cancel button), or None."""
    return _ACTIVE[0] if _ACTIVE else None


class BlenderProgress:
    """The window's timer, progress bar and status text, and redraws of the sidebar."""

    def __init__(self, context: bpy.types.Context) -> None:
        self.wm = context.window_manager
        self.workspace = context.workspace
        self.screen = context.screen
        self.timer = self.wm.event_timer_add(TIMER_STEP, window=context.window)
        self.wm.progress_begin(0.0, 1.0)

    def update(self, fraction: float, text: str) -> None:
        self.wm.progress_update(fraction)
        if self.workspace is not None:
            self.workspace.status_text_set(text)
        for area in getattr(self.screen, "areas", ()):
            if area.type == "VIEW_3D":
                area.tag_redraw()

    def end(self) -> None:
        if self.timer is not None:
            self.wm.event_timer_remove(self.timer)
            self.timer = None
        self.wm.progress_end()
        if self.workspace is not None:
            self.workspace.status_text_set(None)
        for area in getattr(self.screen, "areas", ()):
            if area.type == "VIEW_3D":
                area.tag_redraw()


class ModalGeneration:
    """One running generation: a worker job, its progress display, and what to do with the result."""

    def __init__(self, job: GenerationJob, on_done: Callable[[bpy.types.Context, Generated], str], *,
                 report: Callable[..., object], progress: BlenderProgress | None = None,
                 expected: tuple[type[BaseException], ...] = (ValueError, OSError, RuntimeError)) -> None:  # fmt: skip
        if _ACTIVE:
            raise RuntimeError("a generation is already running; wait for it or cancel it")
        self.job, self.on_done, self.report, self.progress = job, on_done, report, progress
        self.expected = expected
        _ACTIVE.append(self)

    def cancel(self) -> None:
        """Stop at the worker's next step (the Cancel button; Esc)."""
        self.job.cancel()

    def step(self, context: bpy.types.Context, event_type: str) -> set[str]:
        """Handle one event; returns the modal operator's answer."""
        consumed = event_type == "ESC"
        if consumed:
            self.cancel()
        if event_type == "TIMER" or consumed:
            self.job.poll()
        if self.progress is not None:
            self.progress.update(self.job.progress, self.job.status_text)
        if not self.job.finished:
            return {"RUNNING_MODAL"} if consumed else {"PASS_THROUGH"}
        self.close()
        if self.job.state == "cancelled":
            self.report({"WARNING"}, "Generation cancelled; the scene is unchanged")
            return {"CANCELLED"}
        if self.job.state == "failed":
            self.report({"ERROR"}, f"Generation failed: {self.job.error}")
            return {"CANCELLED"}
        try:
            message = self.on_done(context, self.job.result)
        except self.expected as err:
            traceback.print_exc()
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        self.report({"INFO"}, message)
        return {"FINISHED"}

    def close(self) -> None:
        """End the display; cancel the job if it still runs (Blender aborted the operator)."""
        if not self.job.finished:
            self.job.cancel()
        if self.progress is not None:
            self.progress.end()
            self.progress = None
        if self in _ACTIVE:
            _ACTIVE.remove(self)
