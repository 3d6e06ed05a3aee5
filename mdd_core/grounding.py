"""Chained windows kept on the floor (issue 22).

Why a timeline left the floor: a window's last tokens are the ones the denoiser is least sure of,
and with the default model they are often a run of one "standing still" code whose decoded pose
stands 0.3-0.7 m above the floor (code 416 in the README's example, seed 0). Alone, that is the
last second of one clip. Chained, those tokens are exactly the next window's fixed overlap, and the
denoiser continues the pose it is given: the next window stands in the air for all its length,
and so does the one after it. The seam statistics (speed, acceleration) stay continuous.

The fix works on the tokens, window by window, before the next window takes its overlap: where
the lowest foot stands still off the motion's floor (above it or below), those frames are shifted
onto the floor (root height, joint heights, vertical velocities) and re-encoded by the VQ-VAE, and
the re-encoded tokens replace the ones whose frames moved. The next window then starts from a pose
on the floor, and the timeline decodes the same grounded tokens there. Grounding a whole window and
not only its tail matters too: a window that starts seated under "sits down" has nothing left to do
and often drifts up into the same static codes in its middle.

* The floor is the motion's own: the median height of the lowest foot joint over the support frames
  (foot still, ``physics.lowest_foot``) of the timeline so far, this window included, but never more
  than ``MAX_FLOOR_M`` above y = 0 (HumanML3D's floor, which a first window could already float over).
* A flight phase (feet moving) is not moved: a run must hold ``MIN_SUPPORT_FRAMES`` still frames,
  unless it lasts longer than ``MAX_FLIGHT_S`` (no jump's flight does): then the body floats, and
  the run is lowered as a whole until its lowest moment meets the floor.
* The shift rises from 0 where the foot was last at the floor's height, follows the support frames'
  heights, is interpolated between them and falls back to 0 where the foot is down again, so the
  grounded frames join the window's own smoothly.
* Known limit: a motion that really stands on something (stairs, a box) is pulled down to the floor.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from scipy.ndimage import uniform_filter1d

from mdd_core.evaluation.physics import CONTACT_HEIGHT_M, lowest_foot
from mdd_core.representation import features_to_joints
from mdd_core.skeleton import SkeletonDef, get_skeleton

GROUND_TOLERANCE_M = CONTACT_HEIGHT_M  # a still foot this far off the motion's floor is off it (5 cm)
MIN_SUPPORT_FRAMES = 4  # a tail with fewer still-foot frames is a flight phase (a jump), left alone ...
MAX_FLIGHT_S = 1.0  # ... unless it lasts longer than any jump's flight (~0.5-0.8 s): then the body floats
SMOOTH_FRAMES = 5  # moving average of the shift: no kink where it starts
MAX_FLOOR_M = CONTACT_HEIGHT_M  # the motion's floor is never taken higher than this above y = 0 (HumanML3D's)
MIN_SHIFT_M = 0.01  # a token whose frames move less keeps its code (re-encoding is not free)
CONTEXT_TOKENS = 8  # tokens before a window's first new one decoded with it (the decoder's receptive field)


@dataclasses.dataclass(frozen=True)
class Grounding:
    """What grounding did to one sample's window tail (``shift_m`` 0 and no frames: nothing to do)."""

    floor_m: float | None  # the motion's contact height it grounded to (None: no support frame yet)
    shift_m: float  # the largest shift, metres (positive: the tail floated and was lowered)
    first_frame: int | None  # timeline frame where the shift begins
    tokens: int  # tokens re-encoded


def shift_height(features: np.ndarray, offset: np.ndarray, skeleton: str | SkeletonDef = "t2m") -> np.ndarray:
    """Features ``(T, D)`` of a body lowered by ``offset`` ``(T,)`` metres in every frame (negative: raised).

    Root height (column 3) and every joint's height (RIC y) move by the offset; the joint velocities'
    y (rotated about Y only, so y is the world's) lose the offset's change, so the features stay
    consistent for the VQ-VAE encoder. Rotations, the root's ground path and foot contacts are kept.
    """
    j = get_skeleton(skeleton).num_joints
    out = np.array(features, dtype=np.float32, copy=True)
    offset = np.asarray(offset, dtype=np.float32)
    if out.ndim != 2 or offset.shape != (len(out),):
        raise ValueError(f"expected features (T, D) and offset (T,), got {out.shape} and {offset.shape}")
    out[:, 3] -= offset
    out[:, 4 + 1:4 + 3 * (j - 1):3] -= offset[:, None]
    velocity = 4 + 9 * (j - 1)
    change = np.diff(offset, append=offset[-1])  # velocity row t is g[t+1] - g[t]
    out[:, velocity + 1:velocity + 3 * j:3] -= change[:, None]
    return out


def floor_shift(heights: np.ndarray, support: np.ndarray, floor: float, start: int = 0,
                tolerance: float = GROUND_TOLERANCE_M, min_support: int = MIN_SUPPORT_FRAMES,
                max_flight: int | None = None) -> np.ndarray:
    """The per-frame shift ``(T,)`` that puts still feet standing off the floor back on it (zeros: none).

    A run is a stretch of frames, from ``start`` on, whose lowest foot is more than ``tolerance``
    above (or below) ``floor``; it is moved when it holds at least ``min_support`` support frames
    (a flight phase, feet moving, is not). The shift spans the run widened to the frames where the
    foot was at the floor's height, is 0 at those ends, equals the excess height on the support
    frames between, is interpolated across the others and smoothed over ``SMOOTH_FRAMES``.

    A run with feet moving all along but longer than ``max_flight`` frames (None: no limit) is no
    jump: it is lowered as a whole by its smallest excess, so that its lowest moment meets the floor
    and its own ups and downs are kept.
    """
    excess = np.asarray(heights, dtype=np.float64) - floor
    support = np.asarray(support, dtype=bool)
    n = len(excess)
    shift = np.zeros(n)
    frames = np.arange(n)
    for sign in (1.0, -1.0):
        off = (sign * excess > tolerance) & (frames >= start)
        level = np.flatnonzero(sign * excess <= 0)  # frames with the foot at (or through) the floor's height
        edges = np.flatnonzero(np.diff(np.concatenate([[0], off.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            flight = int(support[a:b].sum()) < min_support
            if flight and (max_flight is None or b - a <= max_flight):
                continue
            before, after = level[level < a], level[level >= b]
            begin = max(int(before[-1]) if before.size else start, start)
            end = int(after[0]) if after.size else n - 1
            if flight:  # too long for a jump: the whole run down by its smallest excess
                inner = np.arange(a, b)
                lowest = float(np.min(sign * excess[a:b]))
            else:
                inner = np.flatnonzero(support[begin + 1:end]) + begin + 1
            anchors = np.concatenate([[begin], inner, [end] if after.size else []]).astype(int)
            values = np.maximum(sign * excess[anchors], 0.0) * sign
            if flight:
                values = np.full(len(anchors), lowest * sign)
            values[0] = 0.0
            if after.size:
                values[-1] = 0.0
            run = np.interp(np.arange(begin, end + 1), anchors, values)
            shift[begin:end + 1] = np.where(np.abs(run) > np.abs(shift[begin:end + 1]), run, shift[begin:end + 1])
    if shift.any():
        smooth = uniform_filter1d(shift, SMOOTH_FRAMES, mode="nearest")
        smooth[:start] = 0.0
        return smooth
    return shift


def _heights(features: np.ndarray, skeleton: SkeletonDef, fps: float) -> tuple[np.ndarray, np.ndarray]:
    return lowest_foot(features_to_joints(features, skeleton), fps)


def _decode(vq_vae, tokens: torch.Tensor) -> np.ndarray:
    device = vq_vae.mean.device
    lengths = torch.full((tokens.shape[0],), tokens.shape[1] * vq_vae.config.frames_per_token, dtype=torch.long)
    with torch.inference_mode():
        return vq_vae.denormalize(vq_vae.decode(tokens.to(device), lengths)).float().cpu().numpy()


def _encode(vq_vae, features: np.ndarray) -> torch.Tensor:
    x = torch.as_tensor(features[None], device=vq_vae.mean.device)
    with torch.inference_mode():
        return vq_vae.encode(vq_vae.normalize(x))[0].cpu()


def ground_window(vq_vae, skeleton: str | SkeletonDef, fps: float, tokens: torch.Tensor, first_new_token: int,
                  floor_heights: list[np.ndarray]) -> tuple[torch.Tensor, list[Grounding]]:
    """Ground the window whose new tokens run from ``first_new_token`` to the end of ``tokens``.

    ``tokens`` (S, N) is the timeline so far; ``floor_heights`` holds, per sample, the support-frame
    heights of the windows before (extended in place with this window's, after grounding). Returns
    the tokens with every run of still feet off the floor re-encoded on it, and what was done per sample.
    """
    sk = get_skeleton(skeleton)
    fpt = vq_vae.config.frames_per_token
    span = max(0, first_new_token - CONTEXT_TOKENS)
    start = (first_new_token - span) * fpt
    features = _decode(vq_vae, tokens[:, span:])
    out = tokens.clone()
    report = []
    for i in range(len(tokens)):
        heights, support = _heights(features[i], sk, fps)
        before = floor_heights[i]
        seen = np.concatenate([before, heights[start:][support[start:]]])
        floor = min(float(np.median(seen)), MAX_FLOOR_M) if seen.size >= MIN_SUPPORT_FRAMES else None
        shift = np.zeros(len(heights)) if floor is None else floor_shift(heights, support, floor, start,
                                                                         max_flight=round(MAX_FLIGHT_S * fps))
        moved = np.abs(shift).reshape(-1, fpt).max(axis=1) > MIN_SHIFT_M  # tokens whose frames move
        if not moved.any():
            report.append(Grounding(floor, 0.0, None, 0))
        else:
            grounded = _encode(vq_vae, shift_height(features[i], shift, sk))
            out[i, span:][torch.from_numpy(moved)] = grounded[torch.from_numpy(moved)].to(out.dtype)
            report.append(Grounding(floor, float(shift[np.argmax(np.abs(shift))]),
                                    (span + int(np.flatnonzero(moved)[0])) * fpt, int(moved.sum())))
            heights, support = _heights(_decode(vq_vae, out[i:i + 1, span:])[0], sk, fps)
        floor_heights[i] = np.concatenate([before, heights[start:][support[start:]]])
    return out, report
