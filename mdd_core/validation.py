"""Argument checks shared by every front end (CLI, worker, add-on, Python): plain values in, the
checked value out, or ``ValueError`` naming the argument. numpy only, so the add-on can vendor it."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

MAX_SAMPLES = 64  # per prompt
GUIDANCE_RULES = ("probability", "log")  # paper eq. 8; VQ-Diffusion's rule


def _is_int(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)


def check_length(frames: Any, min_frames: int = 40, max_frames: int = 196, frames_per_token: int = 4,
                 name: str = "length") -> int:
    """``frames`` as an int, or ValueError naming ``name``: min..max frames and a multiple of the token size."""
    if not _is_int(frames):
        raise ValueError(f"{name} must be a whole number of frames, got {frames!r}")
    frames = int(frames)
    if not min_frames <= frames <= max_frames or frames % frames_per_token:
        raise ValueError(f"{name} must be {min_frames}..{max_frames} frames and a multiple of {frames_per_token}, "
                         f"got {frames}")
    return frames


def frames_from_seconds(seconds: Any, fps: float = 20.0, min_frames: int = 40, max_frames: int = 196,
                        frames_per_token: int = 4, name: str = "seconds") -> int:
    """Seconds -> frames, rounded to the nearest multiple of the token size (6.0 s at 20 fps -> 120)."""
    lo, hi = min_frames / fps, max_frames / fps
    if not _is_number(seconds) or not math.isfinite(float(seconds)) or not lo <= float(seconds) <= hi:
        raise ValueError(f"{name} must be {lo:g}..{hi:g} seconds ({min_frames}..{max_frames} frames at {fps:g} fps), "
                         f"got {seconds!r}")
    frames = int(round(float(seconds) * fps / frames_per_token)) * frames_per_token
    return min(max(frames, min_frames + (-min_frames) % frames_per_token), max_frames - max_frames % frames_per_token)


def check_samples(samples: Any, name: str = "samples") -> int:
    if not _is_int(samples) or not 1 <= int(samples) <= MAX_SAMPLES:
        raise ValueError(f"{name} must be a whole number 1..{MAX_SAMPLES}, got {samples!r}")
    return int(samples)


def check_scale(scale: Any, name: str = "scale") -> float:
    if not _is_number(scale) or not math.isfinite(float(scale)) or float(scale) < 0:
        raise ValueError(f"{name} (the guidance scale s) must be a finite number >= 0, got {scale!r}")
    return float(scale)


def check_steps(steps: Any, num_timesteps: int, name: str = "steps") -> int:
    if not _is_int(steps) or not 1 <= int(steps) <= num_timesteps:
        raise ValueError(f"{name} must be a whole number 1..{num_timesteps}, got {steps!r}")
    return int(steps)


def check_seed(seed: Any, name: str = "seed") -> int:
    if not _is_int(seed) or not 0 <= int(seed) < 2**63:
        raise ValueError(f"{name} must be a whole number 0..2**63-1, got {seed!r}")
    return int(seed)


def check_sampling(samples: Any, scale: Any, steps: Any, seed: Any, guidance: Any, num_timesteps: int) -> None:
    """A request's sampling options (None: the model's default), each checked as ``check_*`` does."""
    check_samples(samples)
    if scale is not None:
        check_scale(scale)
    if steps is not None:
        check_steps(steps, num_timesteps)
    if seed is not None:
        check_seed(seed)
    if guidance is not None and guidance not in GUIDANCE_RULES:
        raise ValueError(f"guidance must be one of {GUIDANCE_RULES}, got {guidance!r}")


def check_prompts(prompt: Any, name: str = "prompt") -> list[str]:
    prompts = [prompt] if isinstance(prompt, str) else prompt
    if not isinstance(prompts, Sequence) or not prompts or not all(isinstance(p, str) for p in prompts):
        raise ValueError(f"{name} must be a non-empty string (or a list of them), got {prompt!r}")
    for i, p in enumerate(prompts):
        if not p.strip():
            where = name if isinstance(prompt, str) else f"{name}[{i}]"
            raise ValueError(f"{where} is empty; describe the motion, e.g. 'a person walks forward'")
    return [p.strip() for p in prompts]
