"""One generation request for every front end: the CLI, the worker protocol, the add-on and Python.

A request is a list of segments ``(prompt, frames)`` laid end to end plus the sampling options; a
single prompt is a one-segment request. It is built and checked without the model (numpy only: the
add-on vendors this module), from the model's own limits (``ModelLimits``, read from its JSON files),
and run by ``mdd_core.timeline.run_request``::

    request = GenerationRequest.from_prompt("a person walks forward", seconds=6.0, samples=4, seed=0)
    request = GenerationRequest.from_segments([("a person walks", 10), ("a person jumps", 5)], samples=2)
    result = run_request(pipe, request)

Lengths: people give seconds (a prompt's are rounded to whole tokens, 0.2 s at 20 fps; a timeline's
segments must be whole tokens so that boundaries are exact); ``frames`` is the explicit alternative.
``None`` for ``scale``, ``steps`` and ``guidance`` means the model's default (its ``model_index.json``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mdd_core.validation import (
    _is_int,
    check_length,
    check_prompts,
    check_sampling,
    frames_from_seconds,
)

MAX_TIMELINE_SECONDS = 600.0  # ten minutes: 12,000 frames at 20 fps, ~270 windows
DEFAULT_OVERLAP_TOKENS = 4  # 16 frames = 0.8 s of context fixed at each window's start
_FRAME_TOLERANCE = 1e-3  # frames: seconds * fps this close to a whole token count is exact (float32 from Blender)
REQUEST_FIELDS = ("segments", "samples", "scale", "steps", "seed", "overlap", "guidance")


@dataclasses.dataclass(frozen=True)
class ModelLimits:
    """What a model accepts, from its JSON files alone (no torch): checks before the model loads."""

    fps: float = 20.0
    frames_per_token: int = 4
    min_frames: int = 40  # the shortest window (a whole number of tokens)
    window_frames: int = 196  # the longest window; longer segments are generated window by window
    num_timesteps: int = 100

    @property
    def max_frames(self) -> int:
        """The longest request (a timeline of many windows)."""
        return int(MAX_TIMELINE_SECONDS * self.fps) // self.frames_per_token * self.frames_per_token

    @classmethod
    def from_model_folder(cls, folder: str | Path) -> ModelLimits:
        """Read ``model_index.json``, ``denoiser/config.json`` and ``schedule/config.json`` (ValueError naming the
        file when one is missing or malformed). The skeleton's clip limits come from ``mdd_core.skeleton``."""
        from mdd_core.skeleton import get_skeleton

        folder = Path(folder)

        def read(name: str) -> dict[str, Any]:
            path = folder / name
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
            except FileNotFoundError:
                raise ValueError(f"{path}: file not found (not a pipeline folder?)") from None
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
            except (OSError, UnicodeDecodeError, RecursionError) as exc:
                raise ValueError(f"{path}: cannot read it ({type(exc).__name__})") from None
            if not isinstance(data, dict):
                raise ValueError(f"{path}: expected a JSON object")
            return data

        index, denoiser, schedule = read("model_index.json"), read("denoiser/config.json"), read("schedule/config.json")
        try:
            skeleton = get_skeleton(index["skeleton"])
            fpt = int(index.get("frames_per_token", 4))
            fps = float(index["fps"])
            positions, steps = int(denoiser["max_positions"]), int(schedule["num_timesteps"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{folder}: model files lack or garble {exc}") from None
        if fpt < 1 or not fps > 0 or positions < 1 or steps < 1:
            raise ValueError(f"{folder}: implausible model limits (fps {fps}, frames_per_token {fpt})")
        window = min(skeleton.max_frames, positions * fpt)
        return cls(fps=fps, frames_per_token=fpt, min_frames=skeleton.min_frames + (-skeleton.min_frames) % fpt,
                   window_frames=window - window % fpt, num_timesteps=steps)


DEFAULT_LIMITS = ModelLimits()


@dataclasses.dataclass(frozen=True)
class Segment:
    """One prompt of the timeline and where it lies, in frames (end exclusive)."""

    prompt: str
    seconds: float
    start_frame: int
    end_frame: int

    @property
    def frames(self) -> int:
        return self.end_frame - self.start_frame




# ---------------------------------------------------------------------------
# The request
# ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GenerationRequest:
    """Segments ``((prompt, frames), ...)`` end to end and how to sample them (``None``: the model's default)."""

    segments: tuple[tuple[str, int], ...]
    samples: int = 1
    scale: float | None = None
    steps: int | None = None
    seed: int | None = 0  # None draws one (returned with the result)
    overlap: int | None = None  # tokens fixed at each window's start; None: DEFAULT_OVERLAP_TOKENS
    guidance: str | None = None  # "probability" (paper eq. 8) or "log"

    # -- construction ---------------------------------------------------------------

    @classmethod
    def from_prompt(cls, prompt: str, *, seconds: float | None = None, frames: int | None = None,
                    limits: ModelLimits = DEFAULT_LIMITS, **options: Any) -> GenerationRequest:
        """One prompt: ``seconds`` (rounded to whole tokens; default 6 s) or exactly ``frames``."""
        if seconds is not None and frames is not None:
            raise ValueError("give seconds or frames, not both")
        text = check_prompts(prompt)[0] if isinstance(prompt, str) else check_prompts(prompt, name="prompt")[0]
        lo, hi, fpt = limits.min_frames, limits.max_frames, limits.frames_per_token
        if frames is not None:
            n = check_length(frames, lo, hi, fpt, name="frames")
        else:
            n = frames_from_seconds(6.0 if seconds is None else seconds, limits.fps, lo, hi, fpt, name="seconds")
        return cls(((text, n),), **options)

    @classmethod
    def from_segments(cls, segments: Any, *, limits: ModelLimits = DEFAULT_LIMITS,
                      **options: Any) -> GenerationRequest:
        """``[(prompt, seconds), ...]`` (or ``{"prompt", "seconds"}`` mappings), each an exact number of tokens."""
        parts = check_segments(segments, limits.fps, min_frames=limits.min_frames,
                               frames_per_token=limits.frames_per_token)
        return cls(tuple((s.prompt, s.frames) for s in parts), **options)

    # -- what it describes ----------------------------------------------------------

    @property
    def frames(self) -> int:
        """The whole request, in frames."""
        return sum(n for _, n in self.segments)

    @property
    def prompts(self) -> list[str]:
        return [p for p, _ in self.segments]

    @property
    def starts(self) -> list[int]:
        """First frame of each segment (0 first)."""
        return [int(x) for x in np.cumsum([0] + [n for _, n in self.segments])[:-1]]

    @property
    def name(self) -> str:
        """What the results are named after: the prompts in order."""
        return " > ".join(self.prompts)

    @property
    def markers(self) -> list[tuple[str, int]]:
        """(prompt, first frame) of each segment when there are several: where timeline markers go."""
        if len(self.segments) < 2:
            return []
        return list(zip(self.prompts, self.starts, strict=True))

    def seconds(self, fps: float = DEFAULT_LIMITS.fps) -> list[tuple[str, float]]:
        """The segments as ``(prompt, seconds)``."""
        return [(p, n / fps) for p, n in self.segments]

    # -- checks ---------------------------------------------------------------------

    def check(self, limits: ModelLimits = DEFAULT_LIMITS) -> GenerationRequest:
        """ValueError naming the field when something cannot run on a model with these limits; returns self."""
        if not isinstance(self.segments, tuple | list) or not self.segments:
            raise ValueError("segments: add at least one (prompt, frames) segment")
        fpt, total = limits.frames_per_token, 0
        for i, item in enumerate(self.segments):
            if not isinstance(item, tuple | list) or len(item) != 2:
                raise ValueError(f"segment {i + 1}: expected (prompt, frames), got {item!r}"[:200])
            prompt, frames = item
            where = _label(i, prompt, None)
            if not isinstance(prompt, str) or not prompt.strip():
                raise ValueError(f"{where}: the prompt is empty; describe the motion, e.g. 'a person walks forward'")
            if not _is_int(frames) or frames < limits.min_frames or frames % fpt:
                raise ValueError(f"{where}: {frames!r} frames; expected a whole number >= {limits.min_frames} and a "
                                 f"multiple of {fpt}")
            total += int(frames)
        if total > limits.max_frames:
            raise ValueError(f"segments: {total / limits.fps:g} s in all; at most {limits.max_frames / limits.fps:g} s")
        check_sampling(self.samples, self.scale, self.steps, self.seed, self.guidance, limits.num_timesteps)
        if self.overlap is not None:
            most = limits.window_frames // fpt - limits.min_frames // fpt
            if not _is_int(self.overlap) or not 0 <= self.overlap <= most:
                raise ValueError(f"overlap must be a whole number of tokens 0..{most}, got {self.overlap!r}")
        return self

    # -- the worker protocol ----------------------------------------------------------

    def to_json(self) -> dict[str, Any]:
        """Plain JSON types: ``{"segments": [[prompt, frames], ...], "samples": ..., ...}``."""
        return {"segments": [[p, int(n)] for p, n in self.segments], "samples": self.samples, "scale": self.scale,
                "steps": self.steps, "seed": self.seed, "overlap": self.overlap, "guidance": self.guidance}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> GenerationRequest:
        """The inverse of ``to_json`` (unchecked: call ``check``); ValueError naming a bad or unknown field."""
        unknown = sorted(set(data) - set(REQUEST_FIELDS))
        if unknown:
            raise ValueError(f"unknown request fields {unknown}; expected {list(REQUEST_FIELDS)}"[:300])
        segments = data.get("segments")
        if not isinstance(segments, list) or not all(isinstance(s, list) and len(s) == 2 for s in segments):
            raise ValueError(f"segments must be a list of [prompt, frames], got {segments!r}"[:300])
        options = {k: data[k] for k in REQUEST_FIELDS[1:] if k in data}
        return cls(tuple((s[0], s[1]) for s in segments), **options)


# ---------------------------------------------------------------------------
# Segments from people: (prompt, seconds) pairs, PROMPT:SECONDS text and files
# ---------------------------------------------------------------------------


def _label(i: int, prompt: Any, seconds: Any) -> str:
    text = prompt if isinstance(prompt, str) else repr(prompt)
    if len(text) > 40:
        text = text[:37] + "..."
    return f"segment {i + 1} ({text!r})" if seconds is None else f"segment {i + 1} ({text!r}, {seconds!r} s)"


def _pair(i: int, item: Any) -> tuple[Any, Any]:
    if isinstance(item, Segment):
        return item.prompt, item.seconds
    if isinstance(item, Mapping):
        unknown = sorted(set(item) - {"prompt", "seconds"})
        if unknown or "prompt" not in item or "seconds" not in item:
            raise ValueError(f"segment {i + 1}: expected keys 'prompt' and 'seconds', got {sorted(item)}")
        return item["prompt"], item["seconds"]
    if isinstance(item, Sequence) and not isinstance(item, str) and len(item) == 2:
        return item[0], item[1]
    raise ValueError(f"segment {i + 1}: expected (prompt, seconds), got {item!r}")


def check_segments(segments: Any, fps: float = 20.0, *, min_frames: int = 40, frames_per_token: int = 4,
                   max_seconds: float = MAX_TIMELINE_SECONDS) -> list[Segment]:
    """``(prompt, seconds)`` pairs (or ``{"prompt", "seconds"}`` mappings) -> segments laid end to end.

    ValueError naming the segment (1-based) when a prompt is empty, a duration is not a number, is
    shorter than ``min_frames`` or is not a whole number of tokens, or the total exceeds ``max_seconds``.
    """
    if isinstance(segments, str | Mapping) or not isinstance(segments, Sequence) or not segments:
        raise ValueError(f"segments must be a non-empty list of (prompt, seconds), got {segments!r}")
    token_s = frames_per_token / fps
    out: list[Segment] = []
    start = 0
    for i, item in enumerate(segments):
        prompt, seconds = _pair(i, item)
        where = _label(i, prompt, seconds)
        if not isinstance(prompt, str) or not prompt.strip():
            raise ValueError(f"{where}: the prompt is empty; describe the motion, e.g. 'a person walks forward'")
        if isinstance(seconds, bool) or not isinstance(seconds, int | float | np.integer | np.floating) \
                or not math.isfinite(float(seconds)):
            raise ValueError(f"{where}: the duration must be a number of seconds")
        exact = float(seconds) * fps
        frames = int(round(exact / frames_per_token)) * frames_per_token
        if exact < min_frames - _FRAME_TOLERANCE:
            raise ValueError(f"{where}: shorter than the model's minimum of {min_frames / fps:g} s "
                             f"({min_frames} frames at {fps:g} fps)")
        if abs(exact - frames) > _FRAME_TOLERANCE:
            lo = max(math.floor(exact / frames_per_token) * frames_per_token, min_frames)
            raise ValueError(f"{where}: {exact:g} frames is not a whole number of {frames_per_token}-frame tokens "
                             f"({token_s:g} s); use {lo / fps:g} or {(lo + frames_per_token) / fps:g} s")
        out.append(Segment(prompt.strip(), float(seconds), start, start + frames))
        start += frames
    if start / fps > max_seconds + 1e-9:
        raise ValueError(f"segments: the timeline is {start / fps:g} s; at most {max_seconds:g} s")
    return out


def parse_segment(text: str) -> tuple[str, float]:
    """``"a person jumps:5"`` -> ``("a person jumps", 5.0)`` (split at the last colon)."""
    prompt, sep, seconds = text.rpartition(":")
    try:
        value = float(seconds)
    except ValueError:
        value = None
    if not sep or value is None:
        raise ValueError(f"timeline segment {text!r}: expected PROMPT:SECONDS, e.g. 'a person jumps:5'")
    return prompt.strip(), value


def read_segments(path: str | Path) -> list[tuple[str, float]]:
    """Segments from a file: JSON (a list of ``{"prompt", "seconds"}`` or ``[prompt, seconds]``) or
    text/TSV (one ``PROMPT<TAB>SECONDS`` or ``PROMPT:SECONDS`` per line; blank lines and ``#`` comments
    skipped). Errors name the file (and the line)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the timeline file ({exc.__class__.__name__})") from None
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
        if not isinstance(data, list):
            raise ValueError(f"{path}: expected a JSON list of segments")
        try:
            return [_pair(i, item) for i, item in enumerate(data)]
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if "\t" in line:
            prompt, _, seconds = line.rpartition("\t")
            line = f"{prompt}:{seconds}"
        try:
            out.append(parse_segment(line))
        except ValueError as exc:
            raise ValueError(f"{path}:{n}: {exc}") from None
    if not out:
        raise ValueError(f"{path}: no segments (one PROMPT<TAB>SECONDS per line)")
    return out
