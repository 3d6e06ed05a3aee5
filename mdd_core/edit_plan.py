"""The plans of an edit, in-between or extension, and the add-on's edit request: numpy only (SPEC §8, issue 20).

Which frames form the one window of the pipeline and which of its tokens are fixed is decided here without
a model (``plan_edit``, ``plan_inbetween``, ``plan_extend``); ``mdd_core.editing`` runs them. Kept apart
from it (which imports torch) so that the Blender add-on, which vendors this module, refuses a range that
cannot be edited before any worker starts, with the same message the worker and ``mdd edit`` give.

``EditRequest`` is an edit or an extension of one clip as the add-on sends it: the worker protocol's
``edit`` command carries its ``to_json()`` and the clip's joints (``mdd_core.worker``), and in process
``mdd_core.editing.run_edit`` takes it directly.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from mdd_core.request import DEFAULT_LIMITS, DEFAULT_OVERLAP_TOKENS, ModelLimits
from mdd_core.validation import check_sampling

__all__ = ["CONTEXT_TOKENS", "MIN_GENERATED_FRAMES", "EDIT_KINDS", "EditPlan", "EditRequest", "parse_range",
           "frames_of_seconds", "plan_edit", "plan_inbetween", "plan_extend"]  # fmt: skip

CONTEXT_TOKENS = DEFAULT_OVERLAP_TOKENS  # 4 tokens = 0.8 s of kept motion fixed beside the generated part
MIN_GENERATED_FRAMES = 8  # the shortest range, transition or extension (2 tokens, 0.4 s)
EDIT_KINDS = ("edit", "extend")  # what an EditRequest does to its clip


def parse_range(text: str, fps: float) -> tuple[int, int]:
    """``START:END`` in seconds (``2:5.5``) or frames (``40f:110f``) -> frames (start, end), end exclusive.
    An empty END is the clip's end (returned as -1). ValueError naming ``range``."""
    parts = text.split(":")
    if len(parts) != 2 or not parts[0].strip():
        raise ValueError(f"range {text!r}: expected START:END in seconds (2:5.5) or frames (40f:110f)")

    def frame(item: str) -> int:
        item = item.strip().lower()
        try:
            if item.endswith("f"):
                return int(item[:-1])
            value = float(item)
        except ValueError:
            raise ValueError(f"range {text!r}: {item!r} is not a number of seconds or frames (40f)") from None
        if not math.isfinite(value):
            raise ValueError(f"range {text!r}: {item!r} is not a finite time")
        return int(round(value * fps))

    start = frame(parts[0])
    end = -1 if not parts[1].strip() else frame(parts[1])
    if start < 0:
        raise ValueError(f"range {text!r}: starts before the clip (negative time)")
    if end != -1 and end <= start:
        raise ValueError(f"range {text!r}: END must come after START")
    return start, end


def frames_of_seconds(seconds: float, limits: ModelLimits, name: str = "seconds") -> int:
    """Seconds -> a whole number of tokens of frames (nearest), at least ``MIN_GENERATED_FRAMES``."""
    if not (isinstance(seconds, int | float) and math.isfinite(seconds)) or seconds <= 0:
        raise ValueError(f"{name} must be a positive number of seconds, got {seconds!r}")
    fpt = limits.frames_per_token
    frames = int(round(seconds * limits.fps / fpt)) * fpt
    if frames < MIN_GENERATED_FRAMES:
        raise ValueError(f"{name} {seconds:g}: too short; generate at least {MIN_GENERATED_FRAMES / limits.fps:g} s")
    return frames


# ---------------------------------------------------------------------------
# Plans: which frames form the window, which tokens are fixed (no model needed)
# ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class EditPlan:
    """One window of the pipeline over the pieces of kept motion.

    ``kind`` "edit": the window covers clip frames ``start .. start + frames`` and tokens
    ``new_start .. new_end`` (window tokens) are sampled; the clip's frames ``begin .. end`` are replaced.
    "inbetween" / "extend": the window is ``before`` kept frames (A's tail, the clip's end), then
    ``new_end - new_start`` new tokens, then ``after`` kept frames (B's head; 0 for extend).
    """

    kind: str
    frames: int  # window frames (a whole number of tokens)
    new_start: int  # first sampled token of the window
    new_end: int  # end of the sampled tokens (exclusive)
    start: int = 0  # edit: the window's first clip frame
    begin: int = 0  # edit: first replaced clip frame
    end: int = 0  # edit: end of the replaced clip frames (exclusive)
    before: int = 0  # inbetween/extend: kept frames fixed before the new part
    after: int = 0  # inbetween: kept frames of B fixed after it
    frames_per_token: int = 4

    @property
    def tokens(self) -> int:
        return self.frames // self.frames_per_token

    @property
    def fixed_mask(self) -> np.ndarray:
        """(tokens,) bool: True where the token is kept."""
        mask = np.ones(self.tokens, dtype=bool)
        mask[self.new_start:self.new_end] = False
        return mask

    @property
    def new_frames(self) -> int:
        return (self.new_end - self.new_start) * self.frames_per_token


def _check_clip(frames: int, limits: ModelLimits, name: str) -> None:
    if frames < limits.min_frames:
        raise ValueError(f"{name}: {frames} frames ({frames / limits.fps:g} s) is shorter than the model's minimum "
                         f"{limits.min_frames} frames ({limits.min_frames / limits.fps:g} s)")


def plan_edit(clip_frames: int, begin: int, end: int, limits: ModelLimits, context: int = CONTEXT_TOKENS,
              name: str = "input") -> EditPlan:
    """The window of an edit of frames ``begin .. end`` (end -1: the clip's end) of a clip; ValueError naming
    ``range`` (or ``name`` for the clip) when the range lies outside the clip, is too short, covers it all, or does
    not fit in one window with ``context`` tokens of kept motion on each side that has any."""
    _check_clip(clip_frames, limits, name)
    fps, fpt = limits.fps, limits.frames_per_token
    end = clip_frames if end == -1 else end
    where = f"range {begin / fps:g}:{end / fps:g} s"
    if begin < 0 or begin >= clip_frames or end > clip_frames:
        raise ValueError(f"{where}: outside the clip ({clip_frames} frames, {clip_frames / fps:g} s)")
    if end - begin < MIN_GENERATED_FRAMES:
        raise ValueError(f"{where}: too short; edit at least {MIN_GENERATED_FRAMES / fps:g} s")
    if begin == 0 and end == clip_frames:
        raise ValueError(f"{where}: covers the whole clip; nothing is kept (use mdd generate)")
    window = min(clip_frames // fpt * fpt, limits.window_frames)
    lo = max(0, begin - context * fpt)  # the window must start at or before lo ...
    hi = min(clip_frames, end + context * fpt)  # ... and end at or after hi
    if hi - lo > window:
        longest = window - (context * fpt if begin > 0 else 0) - (context * fpt if end < clip_frames else 0)
        raise ValueError(f"{where}: {(end - begin) / fps:g} s does not fit in one window ({window / fps:g} s) with "
                         f"{context * fpt / fps:g} s of context on each side; edit at most {longest / fps:g} s at once")
    first, last = max(0, hi - window), min(lo, clip_frames - window)  # the window starts in first..last
    start = min(max(begin - (window - (end - begin)) // 2, first), last)  # the range in the middle
    if first <= start + (begin - start) % fpt <= last:
        start += (begin - start) % fpt  # the range then starts on a token boundary
    return EditPlan("edit", window, (begin - start) // fpt, -(-(end - start) // fpt), start=start, begin=begin,
                    end=end, frames_per_token=fpt)


def _context_frames(available: int, fpt: int, context: int) -> int:
    return min(context * fpt, available // fpt * fpt)


def plan_inbetween(frames_a: int, frames_b: int, new_frames: int, limits: ModelLimits,
                   context: int = CONTEXT_TOKENS) -> EditPlan:
    """The window of a transition of ``new_frames`` between the end of A and the start of B."""
    _check_clip(frames_a, limits, "A")
    _check_clip(frames_b, limits, "B")
    fpt = limits.frames_per_token
    before, after = _context_frames(frames_a, fpt, context), _context_frames(frames_b, fpt, context)
    while before + new_frames + after < limits.min_frames:  # a short transition: more context fills the window
        before, after = before + fpt, after + fpt
    if before + new_frames + after > limits.window_frames:
        longest = limits.window_frames - before - after
        raise ValueError(f"seconds {new_frames / limits.fps:g}: longer than one window ({limits.window_frames} "
                         f"frames) minus {(before + after) / limits.fps:g} s of context; at most "
                         f"{longest / limits.fps:g} s")
    n = before + new_frames + after
    return EditPlan("inbetween", n, before // fpt, (before + new_frames) // fpt, before=before, after=after,
                    frames_per_token=fpt)


def plan_extend(clip_frames: int, new_frames: int, limits: ModelLimits, context: int = CONTEXT_TOKENS) -> EditPlan:
    """The window of an extension by ``new_frames``: the clip's last tokens, then the new ones."""
    _check_clip(clip_frames, limits, "input")
    fpt = limits.frames_per_token
    before = _context_frames(clip_frames, fpt, context)
    before = max(before, limits.min_frames - new_frames)  # the window is at least the model's minimum
    if before + new_frames > limits.window_frames:
        longest = limits.window_frames - before
        raise ValueError(f"seconds {new_frames / limits.fps:g}: longer than one window ({limits.window_frames} "
                         f"frames) minus {before / limits.fps:g} s of context; at most {longest / limits.fps:g} s")
    return EditPlan("extend", before + new_frames, before // fpt, (before + new_frames) // fpt, before=before,
                    frames_per_token=fpt)




# ---------------------------------------------------------------------------
# The add-on's request: an edit or an extension of one clip
# ---------------------------------------------------------------------------

EDIT_FIELDS = ("kind", "prompt", "begin", "end", "new_frames", "samples", "scale", "steps", "seed", "guidance",
               "source")  # fmt: skip


def check_clip_joints(joints: Any, name: str = "joints") -> np.ndarray:
    """``joints`` as contiguous float32 (T, 22, 3), metres, Y up; ValueError naming ``name`` otherwise."""
    a = np.asarray(joints)
    if a.ndim != 3 or a.shape[1:] != (22, 3) or a.shape[0] < 1:
        raise ValueError(f"{name}: expected joints of shape (T, 22, 3), got {tuple(a.shape)}")
    if not np.issubdtype(a.dtype, np.number) or not np.isfinite(a).all():
        raise ValueError(f"{name}: joints must be finite numbers")
    return np.ascontiguousarray(a, dtype=np.float32)


@dataclasses.dataclass(frozen=True, eq=False)
class EditRequest:
    """Regenerate frames ``begin .. end`` of ``joints`` (kind "edit"), or add ``new_frames`` after them ("extend"),
    from ``prompt``; sampling options as ``GenerationRequest``'s (``None``: the model's default).

    ``joints`` (T, 22, 3) float32 is the clip itself; ``source`` names where it came from (the add-on: the
    sample's action), for the record only. ``frames`` is the result's length, as for a generation request.
    """

    kind: str
    prompt: str
    joints: np.ndarray
    begin: int = 0  # edit: first regenerated frame of the clip
    end: int = -1  # edit: end of the regenerated frames (exclusive); -1: the clip's end
    new_frames: int = 0  # extend: frames added after the clip (a whole number of tokens)
    samples: int = 1
    scale: float | None = None
    steps: int | None = None
    seed: int | None = 0
    guidance: str | None = None
    source: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "joints", check_clip_joints(self.joints))

    # -- what it describes ----------------------------------------------------------

    @property
    def clip_frames(self) -> int:
        return int(self.joints.shape[0])

    @property
    def frames(self) -> int:
        """The result's frames: the clip's, plus the new ones of an extension."""
        return self.clip_frames + (self.new_frames if self.kind == "extend" else 0)

    @property
    def range(self) -> tuple[int, int]:
        """The clip's frames the model generates, ``(start, end)`` of the result (end exclusive)."""
        if self.kind == "extend":
            return self.clip_frames, self.clip_frames + self.new_frames
        return self.begin, self.clip_frames if self.end == -1 else self.end

    @property
    def name(self) -> str:
        """What the results are named after: ``edit: <prompt>`` or ``extend: <prompt>``."""
        return f"{self.kind}: {self.prompt.strip()}"

    @property
    def markers(self) -> list[tuple[str, int]]:
        return []  # one prompt: no timeline markers

    def describe(self) -> dict[str, Any]:
        """Plain values for the record (the add-on's action properties ``mdd_edit_*``)."""
        a, b = self.range
        return {"edit_kind": self.kind, "edit_prompt": self.prompt.strip(), "edit_start_frame": a,
                "edit_end_frame": b, "edit_source": self.source}  # fmt: skip

    # -- checks ---------------------------------------------------------------------

    def plan(self, limits: ModelLimits = DEFAULT_LIMITS) -> EditPlan:
        """The window (``plan_edit`` / ``plan_extend``); ValueError naming the range or the seconds."""
        if self.kind == "edit":
            return plan_edit(self.clip_frames, self.begin, self.end, limits)
        if not isinstance(self.new_frames, int) or isinstance(self.new_frames, bool) or self.new_frames < 1:
            raise ValueError(f"seconds: extend by a positive number of frames, got {self.new_frames!r}")
        fps, fpt = limits.fps, limits.frames_per_token
        if self.new_frames < MIN_GENERATED_FRAMES:
            raise ValueError(f"seconds {self.new_frames / fps:g}: too short; generate at least "
                             f"{MIN_GENERATED_FRAMES / fps:g} s")
        if self.new_frames % fpt:
            raise ValueError(f"seconds {self.new_frames / fps:g}: not a whole number of {fpt / fps:g} s tokens")
        return plan_extend(self.clip_frames, self.new_frames, limits)

    def check(self, limits: ModelLimits = DEFAULT_LIMITS) -> EditRequest:
        """ValueError naming the field when this cannot run on a model with these limits; returns self."""
        if self.kind not in EDIT_KINDS:
            raise ValueError(f"kind must be one of {EDIT_KINDS}, got {self.kind!r}"[:300])
        if not isinstance(self.prompt, str) or not self.prompt.strip():
            raise ValueError("prompt: the prompt is empty; describe the motion, e.g. 'a person jumps'")
        for name in ("begin", "end"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool):
                raise ValueError(f"{name} must be a whole number of frames, got {value!r}"[:300])
        check_sampling(self.samples, self.scale, self.steps, self.seed, self.guidance, limits.num_timesteps)
        self.plan(limits)
        return self

    # -- the worker protocol ----------------------------------------------------------

    def to_json(self) -> dict[str, Any]:
        """Plain JSON types, every field but the joints (the protocol sends them as a ``.npy`` file)."""
        return {k: getattr(self, k) for k in EDIT_FIELDS}

    @classmethod
    def from_json(cls, data: Mapping[str, Any], joints: np.ndarray) -> EditRequest:
        """The inverse of ``to_json`` with the clip's ``joints`` (unchecked: call ``check``)."""
        if not isinstance(data, Mapping):
            raise ValueError(f"request must be a JSON object of {list(EDIT_FIELDS)}, got {data!r}"[:300])
        unknown = sorted(set(data) - set(EDIT_FIELDS))
        if unknown:
            raise ValueError(f"unknown edit request fields {unknown}; expected {list(EDIT_FIELDS)}"[:300])
        if "kind" not in data or "prompt" not in data:
            raise ValueError("edit request: 'kind' and 'prompt' are required")
        return cls(joints=joints, **dict(data))
