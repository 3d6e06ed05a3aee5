"""Running a ``GenerationRequest``: its segments generated window by window (issue 10, issue 17).

This is the one way from a request to motion for every front end (CLI, worker, add-on, Python); a
single prompt is a one-segment request, generated as one window when it fits in one.

    request = GenerationRequest.from_segments([("a person walks forward", 10), ("a person jumps", 5),
                                               ("a person sits down", 15)], samples=2, seed=0)
    out = run_request(pipe, request)
    out.joints            # (2, 600, 22, 3) metres, Y up, one root trajectory over the 30 s
    out.segment_starts    # [0, 200, 300] frames: where each prompt begins (Blender markers)
    out.seams             # per sample, physics.seam_statistics at every window seam

How it works:

* **Segments.** Each ``(prompt, seconds)`` must be at least the model's minimum (2 s) and a whole
  number of tokens (4 frames = 0.2 s at 20 fps): boundaries are exact, never rounded. A segment may
  be longer than one window; the timeline is at most ``MAX_TIMELINE_SECONDS``.
* **Windows aligned to segments.** Every window belongs to one segment and uses its prompt, so a
  short segment always gets its own prompt (a "mostly covered" rule could drop a 2 s segment). A
  segment longer than a window is split into the fewest windows of balanced size. Window ``k`` starts
  ``overlap_tokens`` tokens before the timeline's end: those tokens are fixed to what is already
  generated (inpainting, SPEC §8), the rest are new. At a segment boundary the fixed tokens are the
  end of the previous action, so the new action starts from where the old one stopped.
* **One decoding pass.** The new tokens of all windows, laid end to end, are decoded by the VQ-VAE
  in one call: its decoder is convolutional, so the frames at a seam see the tokens on both sides,
  exactly as inside a window. ``decode="crossfade"`` (each window decoded alone, features blended
  linearly over the overlap) is kept for comparison (``benchmarks/seams.py``).
* **One root.** The joints come from ``features_to_joints`` over the whole timeline, so the root
  (yaw and position, accumulated from the features' velocities) continues across windows.
* **On the floor.** In a chained request, before the next window takes its overlap, every run of
  still feet off the motion's floor in the new window is shifted onto it and re-encoded
  (``mdd_core.grounding``, issue 22): left alone, a window's floating last tokens became the next
  window's start and the chain stood in the air from there on. A one-window request is left as
  sampled. ``physics`` holds ``physics_metrics`` per window and per segment; ``off_floor`` lists the
  windows whose still feet stand more than ``LEAVES_FLOOR_M`` above the floor.
* **Seeds.** Window 0 samples with the request's seed (so a one-window request is exactly
  ``pipe(prompt, frames, seed=seed)``), window ``k > 0`` with a seed derived from ``(seed, k)``: the
  same seed repeats the whole timeline bit for bit.

``seams`` compares joint speed and acceleration at each seam (the first new frame of a window) with
the frames inside the windows (``physics.seam_statistics``); ``jumps`` lists the visible ones.
"""

from __future__ import annotations

import dataclasses
import math
import secrets
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from mdd_core.evaluation.physics import PhysicsMetrics, SeamStatistics, physics_metrics, seam_statistics
from mdd_core.grounding import Grounding, ground_window
from mdd_core.representation import features_to_joints
from mdd_core.request import DEFAULT_OVERLAP_TOKENS, GenerationRequest, Segment

DECODE_MODES = ("whole", "crossfade")
PHYSICS_FLOOR_M = 0.0  # HumanML3D's floor, which the model's single windows stand on
LEAVES_FLOOR_M = 0.15  # a window whose still feet stand this high on average (floating_m) is off the floor


@dataclasses.dataclass(frozen=True)
class Window:
    """One call of the pipeline: ``overlap`` fixed tokens, then ``new_tokens`` sampled ones.

    Token positions are in the timeline: the window covers ``start_token .. end_token - 1`` and its
    new tokens begin at ``start_token + overlap`` (its seam, unless it is the first window).
    """

    index: int
    segment: int
    start_token: int
    overlap: int
    new_tokens: int

    @property
    def tokens(self) -> int:
        return self.overlap + self.new_tokens

    @property
    def end_token(self) -> int:
        return self.start_token + self.tokens

    @property
    def first_new_token(self) -> int:
        return self.start_token + self.overlap


@dataclasses.dataclass
class GenerationResult:
    """A generated request: ``samples`` rows, every row ``total_frames`` long (no padding)."""

    tokens: torch.Tensor  # (S, N) long, the timeline's tokens
    features: np.ndarray  # (S, T, D) float32, de-normalised features
    joints: np.ndarray  # (S, T, J, 3) float32, metres, Y up, one root over the whole timeline
    segments: list[Segment]
    windows: list[Window]
    window_tokens: list[torch.Tensor]  # per window, (S, window.tokens) as the pipeline returned them
    seams: list[list[SeamStatistics]]  # per sample, one entry per seam frame
    seed: int
    fps: float
    frames_per_token: int
    overlap_tokens: int
    decode: str
    grounding: list[list[Grounding]] = dataclasses.field(default_factory=list)  # per grounded window, per sample
    physics: dict[str, list[list[PhysicsMetrics]]] = dataclasses.field(default_factory=dict)  # see timeline_physics

    def __len__(self) -> int:
        return len(self.joints)

    @property
    def total_frames(self) -> int:
        return int(self.joints.shape[1])

    @property
    def segment_starts(self) -> list[int]:
        """First frame of every segment (0 first): where the add-on puts its markers."""
        return [s.start_frame for s in self.segments]

    @property
    def seam_frames(self) -> list[int]:
        """First new frame of every window after the first (the segment starts are among them)."""
        return [w.first_new_token * self.frames_per_token for w in self.windows[1:]]

    @property
    def jumps(self) -> list[tuple[int, int]]:
        """(sample, seam frame) of every seam with a visible jump (``physics.seam_statistics``)."""
        return [(i, s.frame) for i, row in enumerate(self.seams) for s in row if s.jump]

    @property
    def off_floor(self) -> list[tuple[int, int]]:
        """(sample, window) of every window whose still feet stand more than ``LEAVES_FLOOR_M`` above the floor."""
        return [(i, k) for i, row in enumerate(self.physics.get("windows", [])) for k, m in enumerate(row)
                if m.floating_m > LEAVES_FLOOR_M]

    def motion(self, i: int) -> np.ndarray:
        """Joints (T, J, 3) of sample ``i``."""
        return self.joints[i]

    def describe(self) -> dict[str, Any]:
        """Segments, windows and seam statistics as plain JSON types (``timeline.json``)."""
        fps, fpt = self.fps, self.frames_per_token
        return {
            "fps": fps, "frames": self.total_frames, "seconds": self.total_frames / fps, "seed": self.seed,
            "overlap_tokens": self.overlap_tokens, "overlap_frames": self.overlap_tokens * fpt, "decode": self.decode,
            "segments": [{"prompt": s.prompt, "seconds": s.seconds, "start_frame": s.start_frame,
                          "end_frame": s.end_frame, "start_s": s.start_frame / fps, "end_s": s.end_frame / fps}
                         for s in self.segments],
            "windows": [{"segment": w.segment, "start_frame": w.start_token * fpt, "end_frame": w.end_token * fpt,
                         "fixed_frames": w.overlap * fpt, "new_from_frame": w.first_new_token * fpt}
                        for w in self.windows],
            "seam_frames": self.seam_frames,
            "seams": [[_finite(dataclasses.asdict(s)) for s in row] for row in self.seams],
            "jumps": [{"sample": i, "frame": f, "seconds": f / fps} for i, f in self.jumps],
            **self._describe_floor(),
        }  # fmt: skip

    def _describe_floor(self) -> dict[str, Any]:
        """Physics per window and segment, the grounding done, and the windows off the floor."""
        fps, fpt = self.fps, self.frames_per_token
        spans = window_frames(self.windows, fpt)
        return {
            "physics": {"floor_m": PHYSICS_FLOOR_M, "leaves_floor_m": LEAVES_FLOOR_M,
                        **{part: [[m.as_dict() for m in row] for row in rows] for part, rows in self.physics.items()}},
            "grounding": [{"window": k, "samples": [dataclasses.asdict(g) for g in row]}
                          for k, row in enumerate(self.grounding)],
            "off_floor": [{"sample": i, "window": k, "segment": self.windows[k].segment,
                           "start_s": spans[k][0] / fps, "end_s": spans[k][1] / fps,
                           "floating_m": self.physics["windows"][i][k].floating_m} for i, k in self.off_floor],
        }  # fmt: skip


def floor_summary(out: GenerationResult) -> str:
    """One line on the floor: the worst window's floating, the grounding done, the windows off the floor."""
    windows = out.physics.get("windows", [])
    worst = max((m.floating_m for row in windows for m in row), default=0.0)
    moved = sum(g.tokens > 0 for row in out.grounding for g in row)
    spans = window_frames(out.windows, out.frames_per_token)
    off = ", ".join(f"sample {i} window {k + 1} ({spans[k][0] / out.fps:g}-{spans[k][1] / out.fps:g} s, "
                    f"{windows[i][k].floating_m:.2f} m)" for i, k in out.off_floor) or "none"
    return (f"floor: still feet at most {worst:.2f} m above it (per window, floating_m); {moved} window(s) grounded; "
            f"windows off the floor (> {LEAVES_FLOOR_M:g} m): {off}")


def _finite(row: dict[str, Any]) -> dict[str, Any]:
    """Infinite ratios (a seam moving in a clip that is otherwise still) as None: JSON has no Infinity."""
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in row.items()}


# ---------------------------------------------------------------------------
# Windows
# ---------------------------------------------------------------------------


def plan_windows(segment_tokens: Sequence[int], overlap_tokens: int, max_tokens: int = 49,
                 min_tokens: int = 10) -> list[Window]:
    """Windows of at most ``max_tokens``, aligned to the segments, each starting with
    ``min(overlap_tokens, tokens so far)`` fixed tokens; a segment gets the fewest windows whose
    new tokens, split as evenly as possible, fit."""
    if not 0 <= overlap_tokens <= max_tokens - min_tokens:
        raise ValueError(f"overlap_tokens must be 0..{max_tokens - min_tokens}, got {overlap_tokens}")
    windows: list[Window] = []
    done = 0
    for s, n in enumerate(segment_tokens):
        if n < min_tokens:
            raise ValueError(f"segment {s + 1}: {n} tokens, fewer than the minimum {min_tokens}")
        for m in range(1, n + 1):
            plan, d, left = [], done, n
            for j in range(m):
                overlap, new = min(overlap_tokens, d), -(-left // (m - j))
                plan.append((overlap, new))
                d, left = d + new, left - new
            if all(o + k <= max_tokens for o, k in plan):
                break
        for overlap, new in plan:
            windows.append(Window(len(windows), s, done - overlap, overlap, new))
            done += new
    return windows


def window_seed(seed: int, index: int) -> int:
    """The seed of window ``index``: the user's own for the first, independent streams for the others."""
    if index == 0:
        return int(seed)
    return int(np.random.SeedSequence([seed, index]).generate_state(1, np.uint64)[0] >> np.uint64(1))


# ---------------------------------------------------------------------------
# Decoding and seams
# ---------------------------------------------------------------------------


def timeline_tokens(windows: Sequence[Window], window_tokens: Sequence[torch.Tensor]) -> torch.Tensor:
    """The new tokens of every window, end to end: (S, N)."""
    return torch.cat([t[:, w.overlap:] for w, t in zip(windows, window_tokens, strict=True)], dim=1)


def _decode(vq_vae, tokens: torch.Tensor) -> torch.Tensor:
    device = vq_vae.mean.device
    lengths = torch.full((tokens.shape[0],), tokens.shape[1] * vq_vae.config.frames_per_token, dtype=torch.long)
    with torch.inference_mode():
        return vq_vae.denormalize(vq_vae.decode(tokens.to(device), lengths)).float().cpu()


def decode_timeline(vq_vae, windows: Sequence[Window], window_tokens: Sequence[torch.Tensor],
                    mode: str = "whole") -> np.ndarray:
    """De-normalised features (S, T, D) of a timeline.

    ``"whole"``: the timeline's tokens decoded in one pass. ``"crossfade"``: each window decoded on
    its own, its fixed frames blended linearly into what precedes (weight rising from 0 to 1 across
    them); without overlap the windows simply abut.
    """
    if mode not in DECODE_MODES:
        raise ValueError(f"decode must be one of {DECODE_MODES}, got {mode!r}")
    if mode == "whole":
        return _decode(vq_vae, timeline_tokens(windows, window_tokens)).numpy()
    fpt = vq_vae.config.frames_per_token
    parts: list[torch.Tensor] = []
    for w, tokens in zip(windows, window_tokens, strict=True):
        feats = _decode(vq_vae, tokens)
        fixed = w.overlap * fpt
        if fixed:
            done = torch.cat(parts, dim=1)
            weight = (torch.arange(fixed, dtype=torch.float32) + 0.5) / fixed
            blended = (1 - weight)[None, :, None] * done[:, -fixed:] + weight[None, :, None] * feats[:, :fixed]
            parts = [done[:, :-fixed], blended]
        parts.append(feats[:, fixed:])
    return torch.cat(parts, dim=1).numpy()


def window_frames(windows: Sequence[Window], frames_per_token: int) -> list[tuple[int, int]]:
    """The frames each window adds, ``(start, end)``: its new tokens (they tile the timeline)."""
    return [(w.first_new_token * frames_per_token, w.end_token * frames_per_token) for w in windows]


def timeline_physics(joints: np.ndarray, windows: Sequence[Window], segments: Sequence[Segment], fps: float,
                     frames_per_token: int) -> dict[str, list[list[PhysicsMetrics]]]:
    """``physics_metrics`` (floor at ``PHYSICS_FLOOR_M``) per sample over each window's new frames and
    each segment: ``{"windows": [[...] per sample], "segments": [[...] per sample]}``."""
    parts = {"windows": window_frames(windows, frames_per_token),
             "segments": [(s.start_frame, s.end_frame) for s in segments]}
    return {name: [[physics_metrics(j[a:b], fps, floor=PHYSICS_FLOOR_M) for a, b in spans] for j in joints]
            for name, spans in parts.items()}


def timeline_seams(joints: np.ndarray, seam_frames: Sequence[int], fps: float) -> list[list[SeamStatistics]]:
    """``physics.seam_statistics`` of every sample (empty lists when there is no seam)."""
    if not len(seam_frames):
        return [[] for _ in range(len(joints))]
    return [seam_statistics(j, list(seam_frames), fps) for j in joints]


# ---------------------------------------------------------------------------
# Generation
# ---------------------------------------------------------------------------


def run_request(pipe, request: GenerationRequest, callback: Callable[[int, int], bool | None] | None = None, *,
                decode: str = "whole", ground: bool = True) -> GenerationResult:
    """Generate ``request`` with ``pipe`` (an ``MDDPipeline``); everything is checked before the first step.

    ``callback(step, total)`` counts the steps of all windows; returning False cancels
    (``GenerationCancelled``, nothing returned). ``decode``: ``"whole"`` (one decoding pass, the default)
    or ``"crossfade"`` (each window alone, blended over the overlap; for comparison). ``ground``: in a
    chained request, put every window's still feet back on the motion's floor before the next window
    takes its overlap (``mdd_core.grounding``); False chains the tokens as sampled (for comparison).
    """
    if not isinstance(request, GenerationRequest):
        raise ValueError(f"request must be a GenerationRequest, got {type(request).__name__}")
    request.check(pipe.limits)
    if decode not in DECODE_MODES:
        raise ValueError(f"decode must be one of {DECODE_MODES}, got {decode!r}")
    if callback is not None and not callable(callback):
        raise ValueError(f"callback must be callable, got {callback!r}")
    fpt, samples = pipe.frames_per_token, request.samples
    parts = [Segment(p, n / pipe.fps, start, start + n)
             for (p, n), start in zip(request.segments, request.starts, strict=True)]
    _check_prompt_lengths(pipe, parts)
    steps = pipe.sampling["steps"] if request.steps is None else request.steps
    seed = secrets.randbits(63) if request.seed is None else request.seed
    overlap = DEFAULT_OVERLAP_TOKENS if request.overlap is None else int(request.overlap)
    windows = plan_windows([s.frames // fpt for s in parts], overlap, pipe.max_frames // fpt, pipe.min_frames // fpt)

    total = steps * len(windows)
    generated: list[torch.Tensor] = []
    grounding: list[list[Grounding]] = []
    floor_heights = [np.zeros(0) for _ in range(samples)]
    so_far = torch.zeros(samples, 0, dtype=torch.long)
    for w in windows:
        fixed_tokens = fixed_mask = None
        if w.overlap:
            fixed_tokens = torch.zeros(samples, w.tokens, dtype=torch.long)
            fixed_tokens[:, : w.overlap] = so_far[:, -w.overlap:]
            fixed_mask = torch.zeros(samples, w.tokens, dtype=torch.bool)
            fixed_mask[:, : w.overlap] = True
        on_step = None
        if callback is not None:
            offset = w.index * steps
            on_step = lambda i, n, offset=offset: callback(offset + i, total)  # noqa: E731
        out = pipe(parts[w.segment].prompt, w.tokens * fpt, samples=samples, scale=request.scale, steps=steps,
                   seed=window_seed(seed, w.index), callback=on_step, fixed_tokens=fixed_tokens,
                   fixed_mask=fixed_mask, guidance=request.guidance, output_type="tokens")
        so_far = torch.cat([so_far, out.tokens[:, w.overlap:]], dim=1)
        if ground and len(windows) > 1:  # before the next window takes its overlap from these tokens
            so_far, done = ground_window(pipe.vq_vae, pipe.skeleton, pipe.fps, so_far, w.first_new_token, floor_heights)
            grounding.append(done)
        generated.append(torch.cat([out.tokens[:, : w.overlap], so_far[:, w.first_new_token:]], dim=1))

    features = decode_timeline(pipe.vq_vae, windows, generated, decode)
    joints = features_to_joints(features, pipe.skeleton).astype(np.float32)
    result = GenerationResult(tokens=so_far, features=features, joints=joints, segments=parts, windows=windows,
                              window_tokens=generated, seams=[], seed=seed, fps=pipe.fps, frames_per_token=fpt,
                              overlap_tokens=overlap, decode=decode, grounding=grounding)
    result.seams = timeline_seams(joints, result.seam_frames, pipe.fps)
    result.physics = timeline_physics(joints, windows, parts, pipe.fps, fpt)
    return result


def _check_prompt_lengths(pipe, segments: list[Segment]) -> None:
    """Every prompt fits the text encoder: checked before the first window runs."""
    prompts = [s.prompt for s in segments]
    counts = [len(ids) for ids in pipe.text_encoder.tokenizer(prompts)["input_ids"]]
    for i, (s, n) in enumerate(zip(segments, counts, strict=True)):
        if n > pipe.text_encoder.max_tokens:
            where = "prompt" if len(segments) == 1 else f"segment {i + 1} ({s.prompt[:37]!r})"
            raise ValueError(f"{where}: the prompt has {n} tokens; the text encoder accepts at most "
                             f"{pipe.text_encoder.max_tokens}")
