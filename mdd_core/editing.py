"""Editing real motion with text (issue 20): keep part of a clip, regenerate the rest from a prompt.

Discrete diffusion with fixed tokens inpaints (SPEC §8): the kept motion is encoded to VQ-VAE tokens,
those tokens are fixed, the others are sampled from the prompt. Three operations share the machinery::

    pipe = MDDPipeline.from_pretrained()
    joints = read_motion("take.bvh")                                   # (T, 22, 3) metres, Y up, 20 fps
    out = edit_motion(pipe, joints, 40, 100, "a person jumps", seed=0)  # frames 40..99 regenerated
    out = inbetween_motion(pipe, a, b, 40, "a person turns around")    # 2 s from the end of a to b
    out = extend_motion(pipe, joints, 60, "a person sits down")        # 3 s more after the clip
    out.joints  # (samples, T', 22, 3)

The plans (which frames form the window, which tokens are fixed) are numpy only, in
``mdd_core.edit_plan`` (re-exported here), so that the Blender add-on refuses a bad range without torch;
``run_edit`` runs the add-on's ``EditRequest`` (in process, or the worker's ``edit`` command).

How the pieces are put together:

* **Tokens.** The kept clip is turned into HumanML3D features over the whole clip
  (``representation.joints_to_features``; the features are local to each frame, so any span of
  them may be cut out) and a span is encoded with a few tokens of context on either side, so that
  the encoder's convolutions see the real neighbours, not padding.
* **One window.** Fixed and new tokens form one window of the pipeline (at most ``window_frames``,
  196 frames): the range (or the new part) plus ``CONTEXT_TOKENS`` fixed tokens on every side that
  has motion, or, for an edit of a clip that fits, the whole clip.
* **Kept frames are the input's own.** The generated window is decoded, retargeted to the input's
  bone lengths (``representation.uniform_skeleton``) and placed in the input's world frame by a
  rotation about Y and a translation fitted on the frames just before the generated part, its root
  pinned to the input's last kept frame. Only the generated frames come from the model: outside
  them the output is the input, before the part exactly, after it moved rigidly (rotated about Y
  and translated in XZ, so it stays on its floor) so that it continues from where the generated
  root ends.
* **Seams.** The generated frames carry the difference in position and velocity to the kept
  neighbour at each border, fading out over ``BLEND_FRAMES`` frames (an offset blend: the kept
  frames stay untouched, and the joints leave or reach them at their own speed). ``seams`` holds
  ``physics.seam_statistics`` at each border; ``benchmarks/edit_seams.py`` measured the margin.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mdd_core.edit_plan import (  # noqa: F401  (re-exported: the plans are part of this module's interface)
    CONTEXT_TOKENS,
    MIN_GENERATED_FRAMES,
    EditPlan,
    EditRequest,
    frames_of_seconds,
    parse_range,
    plan_edit,
    plan_extend,
    plan_inbetween,
)
from mdd_core.errors import MotionFormatError
from mdd_core.evaluation.physics import SeamStatistics, seam_statistics
from mdd_core.representation import joints_to_features, uniform_skeleton
from mdd_core.request import Segment
from mdd_core.skeleton import get_skeleton

ANCHOR_FRAMES = 8  # kept frames the placement's rotation is fitted on (0.4 s)
BLEND_FRAMES = 8  # the offset fades over this many generated frames at each border (0.4 s; measured, README)
MATCH_VELOCITY = True  # the blend also carries the border's velocity difference (measured, README)


# ---------------------------------------------------------------------------
# Input
# ---------------------------------------------------------------------------


def read_motion(path: str | Path, num_joints: int = 22) -> np.ndarray:
    """Joints (T, 22, 3) float32, metres, Y up, 20 fps, of a ``.npy`` file or of any mocap file the importer
    reads (``mdd_core.mocap.import_file``: BVH, ASF/AMC, plain or ``.xz``). ``MotionFormatError`` names the file."""
    path = Path(path)
    if not path.is_file():
        raise MotionFormatError(str(path), "file not found" if not path.exists() else "not a file")
    if path.suffix.lower() == ".npy":
        try:
            joints = np.load(path, allow_pickle=False)  # never unpickle a user's file
        except (ValueError, OSError, EOFError) as exc:
            raise MotionFormatError(str(path), f"not a readable .npy array ({str(exc).splitlines()[0]})") from None
        if joints.ndim != 3 or joints.shape[1:] != (num_joints, 3):
            raise MotionFormatError(str(path), f"expected joints of shape (T, {num_joints}, 3), got "
                                               f"{tuple(joints.shape)}")
        if not np.issubdtype(joints.dtype, np.number) or not np.isfinite(joints).all():
            raise MotionFormatError(str(path), "joints must be finite numbers")
        return np.ascontiguousarray(joints, dtype=np.float32)
    from mdd_core.mocap import import_file

    return np.ascontiguousarray(import_file(path).joints, dtype=np.float32)


# ---------------------------------------------------------------------------
# Geometry: features, tokens, placement, blending
# ---------------------------------------------------------------------------


def clip_features(joints: np.ndarray) -> np.ndarray:
    """HumanML3D features (T, D) of a whole clip: ``joints_to_features`` gives T - 1 rows (velocities need the
    next frame); the last one is repeated so that every frame has its row."""
    features = joints_to_features(joints)
    return np.concatenate([features, features[-1:]], axis=0)


def encode_span(vq_vae: Any, features: np.ndarray, start: int, tokens: int, pad_tokens: int = CONTEXT_TOKENS
                ) -> torch.Tensor:
    """Tokens (tokens,) of ``features[start : start + 4 * tokens]``, encoded with up to ``pad_tokens`` tokens of
    the clip on either side (the encoder's convolutions then see real neighbours, not zero padding)."""
    fpt = vq_vae.config.frames_per_token
    stop = start + tokens * fpt
    if start < 0 or stop > len(features):
        raise ValueError(f"span {start}..{stop} lies outside the {len(features)} frames of features")
    lo = start - fpt * min(pad_tokens, start // fpt)
    hi = stop + fpt * min(pad_tokens, (len(features) - stop) // fpt)
    x = torch.as_tensor(features[lo:hi][None], dtype=torch.float32, device=vq_vae.mean.device)
    with torch.inference_mode():
        codes = vq_vae.encode(vq_vae.normalize(x))[0].cpu().clone()  # clone: a normal tensor, editable outside
    first = (start - lo) // fpt
    return codes[first:first + tokens].clone()


def bone_offsets(joints: np.ndarray, skeleton: str = "t2m") -> np.ndarray:
    """Offsets (J, 3) with the clip's median bone lengths (a generated clip's vary a little from frame to frame)."""
    sk = get_skeleton(skeleton)
    parents = sk.parents
    lengths = np.zeros(sk.num_joints, dtype=np.float32)
    lengths[1:] = np.median(np.linalg.norm(joints[:, 1:] - joints[:, parents[1:]], axis=-1), axis=0)
    return lengths[:, None] * sk.raw_offsets.astype(np.float32)


def yaw_matrix(angle: float) -> np.ndarray:
    """Rotation about +Y by ``angle`` radians (3, 3): x' = x cos + z sin, z' = -x sin + z cos."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclasses.dataclass(frozen=True)
class Placement:
    """A rotation about Y then a translation: ``p' = R(yaw) p + translation`` (metres)."""

    yaw: float  # radians
    translation: tuple[float, float, float]

    def apply(self, joints: np.ndarray) -> np.ndarray:
        return joints.astype(np.float64) @ yaw_matrix(self.yaw).T + np.asarray(self.translation)

    def as_dict(self) -> dict[str, Any]:
        return {"yaw_deg": math.degrees(self.yaw), "translation_m": list(self.translation)}


def fit_placement(moving: np.ndarray, target: np.ndarray, pin: int, vertical: bool = True) -> Placement:
    """The placement of ``moving`` (K, J, 3) onto ``target`` (K, J, 3): the yaw that best aligns the two (least
    squares over every joint and frame, each set centred in XZ), and the translation that puts ``moving``'s root
    at frame ``pin`` exactly on ``target``'s; ``vertical=False`` moves only in XZ (kept motion stays on its floor)."""
    p = moving.reshape(-1, 3).astype(np.float64)
    q = target.reshape(-1, 3).astype(np.float64)
    p, q = p - p.mean(axis=0), q - q.mean(axis=0)
    # maximise sum q . R p over the angle: tan = sum(qx pz - qz px) / sum(qx px + qz pz)
    yaw = math.atan2(float((q[:, 0] * p[:, 2] - q[:, 2] * p[:, 0]).sum()),
                     float((q[:, 0] * p[:, 0] + q[:, 2] * p[:, 2]).sum()))
    root = moving[pin, 0].astype(np.float64) @ yaw_matrix(yaw).T
    shift = target[pin, 0] - root
    if not vertical:
        shift[1] = 0.0
    return Placement(yaw, tuple(float(v) for v in shift))


def fade(frames: int, margin: int) -> np.ndarray:
    """(frames,) weights of a border's offset, ``k`` frames away from the kept neighbour: near 1 next to it, down
    to 0 after ``margin`` frames (smoothstep, so that the offset adds no kink where it ends)."""
    k = np.arange(frames, dtype=np.float64)
    x = np.clip(1.0 - (k + 1.0) / (margin + 1.0), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


Border = tuple[np.ndarray, np.ndarray]  # (kept frames, generated frames at the same times), each (K, J, 3)


def _border(kept: np.ndarray, generated: np.ndarray, frames: int = 2) -> Border:
    """The border's last (``kept`` before the part) or first (after it) frames, at most ``frames``: see ``splice``."""
    k = min(frames, len(kept), len(generated))
    return kept[:k], generated[:k]


def splice(generated: np.ndarray, before: Border | None, after: Border | None, margin: int,
           velocity: bool = MATCH_VELOCITY) -> np.ndarray:
    """``generated`` (N, J, 3) carrying, at each border with kept motion, the difference between the kept motion
    next to it and ``generated``'s own there, fading out over ``margin`` frames (``fade``).

    ``before`` holds the kept frames just before the part and ``generated``'s frames at the same times (time
    order), ``after`` those just after it; None where nothing is kept on that side. With two frames and
    ``velocity``, the difference in velocity is carried too (growing with the distance from the border, then
    fading), so that the joints leave the kept frame at its own speed.
    """
    out = generated.astype(np.float64)
    n = len(out)
    if not margin:
        return out
    k = np.arange(1, n + 1, dtype=np.float64)[:, None, None]  # frames from the border
    for side, weights in ((before, fade(n, margin)), (after, fade(n, margin)[::-1])):
        if side is None:
            continue
        kept, gen = (np.asarray(x, dtype=np.float64) for x in side)
        near = -1 if side is before else 0  # the kept frame next to the part
        offset = (kept[near] - gen[near])[None]
        if velocity and len(kept) >= 2:
            dv = (kept[-1] - kept[-2]) - (gen[-1] - gen[-2])  # per frame, in time order
            steps = k if side is before else -k[::-1]
            offset = offset + steps * dv[None]
        out += weights[:, None, None] * offset
    return out


# ---------------------------------------------------------------------------
# The result
# ---------------------------------------------------------------------------


@dataclasses.dataclass
class EditResult:
    """An edited, in-betweened or extended motion: ``samples`` rows of ``total_frames`` (no padding).

    ``generated`` is the output's frames that come from the model (``start, end``); every other frame is the
    input's: ``kept`` lists them as ``(start, end, source, source_start)``, and ``moved`` holds, per sample, the
    placement of each piece that was moved rigidly (the part after an edit, B) and of the generated part.
    """

    kind: str
    prompt: str
    joints: np.ndarray  # (S, T, J, 3) float32, metres, Y up
    tokens: torch.Tensor  # (S, N) the window's tokens
    plan: EditPlan
    generated: tuple[int, int]
    kept: list[tuple[int, int, str, int]]
    moved: list[dict[str, Any]]
    seams: list[list[SeamStatistics]]  # per sample, at every border between kept and generated frames
    blend_frames: int
    seed: int
    fps: float

    def __len__(self) -> int:
        return len(self.joints)

    @property
    def total_frames(self) -> int:
        return int(self.joints.shape[1])

    @property
    def segments(self) -> list[Segment]:
        """One segment (the preview's title: what was generated where): what ``generate.write_outputs`` reads."""
        a, b = self.generated
        title = f"{self.kind} {a / self.fps:g}-{b / self.fps:g} s: {self.prompt}"
        return [Segment(title, self.total_frames / self.fps, 0, self.total_frames)]

    @property
    def seam_frames(self) -> list[int]:
        return [s.frame for s in self.seams[0]] if self.seams else []

    @property
    def jumps(self) -> list[tuple[int, int]]:
        return [(i, s.frame) for i, row in enumerate(self.seams) for s in row if s.jump]

    def motion(self, i: int) -> np.ndarray:
        return self.joints[i]

    def describe(self) -> dict[str, Any]:
        """What was kept, generated and moved, and the seams, as plain JSON types."""
        fps = self.fps
        a, b = self.generated
        return {
            "kind": self.kind, "frames": self.total_frames, "seconds": self.total_frames / fps,
            "generated": {"start_frame": a, "end_frame": b, "frames": b - a, "start_s": a / fps, "end_s": b / fps},
            "kept": [{"start_frame": s, "end_frame": e, "frames": e - s, "source": src, "source_start_frame": k}
                     for s, e, src, k in self.kept],
            "kept_frames": sum(e - s for s, e, _, _ in self.kept),
            "window": {"frames": self.plan.frames, "tokens": self.plan.tokens,
                       "fixed_tokens": int(self.plan.fixed_mask.sum()), "new_tokens": self.plan.new_end -
                       self.plan.new_start, "clip_start_frame": self.plan.start if self.kind == "edit" else None},
            "blend_frames": self.blend_frames, "moved": self.moved,
            "seams": [[_finite(dataclasses.asdict(s)) for s in row] for row in self.seams],
            "jumps": [{"sample": i, "frame": f, "seconds": f / fps} for i, f in self.jumps],
        }  # fmt: skip


def _finite(row: dict[str, Any]) -> dict[str, Any]:
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in row.items()}


# ---------------------------------------------------------------------------
# Generation
# ---------------------------------------------------------------------------

Sampling = dict[str, Any]  # samples, scale, steps, seed, guidance, callback: passed to the pipeline


def _generate(pipe: Any, prompt: str, plan: EditPlan, fixed: torch.Tensor, reference: np.ndarray,
              sampling: Sampling) -> tuple[Any, list[np.ndarray]]:
    """Sample the window with ``fixed`` tokens (zeros where new) and retarget each sample to the bone lengths of
    ``reference`` joints (T, J, 3); returns the pipeline's output and the joints (frames, J, 3) per sample."""
    out = pipe(prompt, plan.frames, fixed_tokens=fixed, fixed_mask=torch.from_numpy(plan.fixed_mask), **sampling)
    offsets = bone_offsets(reference, pipe.skeleton.name)
    return out, [uniform_skeleton(j, offsets, pipe.skeleton) for j in out.joints]


def _anchor(n: int) -> int:
    return max(1, min(ANCHOR_FRAMES, n))


def _seams(joints: np.ndarray, frames: list[int], fps: float) -> list[list[SeamStatistics]]:
    inside = [f for f in frames if 1 <= f <= joints.shape[1] - 1]
    return [seam_statistics(j, inside, fps) if inside else [] for j in joints]


def edit_motion(pipe: Any, joints: np.ndarray, begin: int, end: int, prompt: str, *, context: int = CONTEXT_TOKENS,
                blend_frames: int = BLEND_FRAMES, velocity: bool = MATCH_VELOCITY, **sampling: Any) -> EditResult:
    """Regenerate frames ``begin .. end`` (end -1: to the clip's end) of ``joints`` (T, 22, 3) from ``prompt``.

    The frames before ``begin`` are the input's exactly; those from ``end`` on are the input's moved rigidly
    (about Y) to continue from where the generated root ends. ``sampling``: the pipeline's ``samples``,
    ``scale``, ``steps``, ``seed``, ``guidance``, ``callback``.
    """
    joints = np.asarray(joints, dtype=np.float32)
    plan = plan_edit(len(joints), begin, end, pipe.limits, context)
    begin, end = plan.begin, plan.end
    w, n_frames = plan.start, len(joints)
    fixed = encode_span(pipe.vq_vae, clip_features(joints), w, plan.tokens)
    fixed[~torch.from_numpy(plan.fixed_mask)] = 0
    out, windows = _generate(pipe, prompt, plan, fixed, joints, sampling)
    rows, moved = [], []
    for g in windows:
        if begin > 0:  # the generated part continues from the kept frames before it
            k = _anchor(begin - w)
            place = fit_placement(g[begin - w - k:begin - w], joints[begin - k:begin], pin=k - 1)
            g = place.apply(g)
            tail = None
            if end < n_frames:  # the rest follows from where the generated root ends
                k = _anchor(w + plan.frames - end)
                tail = fit_placement(joints[end:end + k], g[end - w:end - w + k], pin=0, vertical=False)
        else:  # an edit of the clip's start leads into the kept rest
            k = _anchor(w + plan.frames - end)
            place = fit_placement(g[end - w:end - w + k], joints[end:end + k], pin=0)
            g, tail = place.apply(g), None
        after = joints[end:] if tail is None else tail.apply(joints[end:])
        k = min(2, begin - w)
        middle = splice(g[begin - w:end - w],
                        (joints[begin - k:begin], g[begin - w - k:begin - w]) if begin > 0 else None,
                        _border(after, g[end - w:]) if end < n_frames else None, blend_frames, velocity)
        rows.append(np.concatenate([joints[:begin], middle, after]).astype(np.float32))
        moved.append({"generated": place.as_dict(), **({"after": tail.as_dict()} if tail is not None else {})})
    result = np.stack(rows)
    kept = [(0, begin, "input", 0)] if begin > 0 else []
    kept += [(end, n_frames, "input", end)] if end < n_frames else []
    return EditResult("edit", prompt, result, out.tokens, plan, (begin, end), kept, moved,
                      _seams(result, [begin, end], pipe.fps), blend_frames, out.seed, pipe.fps)


def inbetween_motion(pipe: Any, a: np.ndarray, b: np.ndarray, new_frames: int, prompt: str, *,
                     context: int = CONTEXT_TOKENS, blend_frames: int = BLEND_FRAMES, velocity: bool = MATCH_VELOCITY,
                     **sampling: Any) -> EditResult:
    """A transition of ``new_frames`` from the end of clip ``a`` to the start of clip ``b`` (each (T, 22, 3)).

    The output is A exactly, the transition, then B moved rigidly (rotated about Y, translated) to start where
    the generated root ends."""
    a, b = np.asarray(a, dtype=np.float32), np.asarray(b, dtype=np.float32)
    plan = plan_inbetween(len(a), len(b), new_frames, pipe.limits, context)
    fpt = plan.frames_per_token
    fixed = torch.zeros(plan.tokens, dtype=torch.long)
    fixed[:plan.new_start] = encode_span(pipe.vq_vae, clip_features(a), len(a) - plan.before, plan.before // fpt)
    fixed[plan.new_end:] = encode_span(pipe.vq_vae, clip_features(b), 0, plan.after // fpt)
    out, windows = _generate(pipe, prompt, plan, fixed, a, sampling)
    s, e = plan.before, plan.before + new_frames  # the transition in the window
    rows, moved = [], []
    for g in windows:
        k = _anchor(s)
        place = fit_placement(g[s - k:s], a[len(a) - k:], pin=k - 1)
        g = place.apply(g)
        k = _anchor(plan.after)
        then = fit_placement(b[:k], g[e:e + k], pin=0, vertical=False)
        b_moved = then.apply(b)
        middle = splice(g[s:e], (a[-2:], g[s - 2:s]), (b_moved[:2], g[e:e + 2]), blend_frames, velocity)
        rows.append(np.concatenate([a, middle, b_moved]).astype(np.float32))
        moved.append({"generated": place.as_dict(), "B": then.as_dict()})
    result = np.stack(rows)
    ta = len(a)
    return EditResult("inbetween", prompt, result, out.tokens, plan, (ta, ta + new_frames),
                      [(0, ta, "A", 0), (ta + new_frames, ta + new_frames + len(b), "B", 0)], moved,
                      _seams(result, [ta, ta + new_frames], pipe.fps), blend_frames, out.seed, pipe.fps)


def extend_motion(pipe: Any, joints: np.ndarray, new_frames: int, prompt: str, *, context: int = CONTEXT_TOKENS,
                  blend_frames: int = BLEND_FRAMES, velocity: bool = MATCH_VELOCITY, **sampling: Any) -> EditResult:
    """``new_frames`` more after the end of ``joints`` (T, 22, 3): the clip's last tokens fixed at the window's
    start, the rest sampled from ``prompt``; the output is the input exactly, then the new part."""
    joints = np.asarray(joints, dtype=np.float32)
    plan = plan_extend(len(joints), new_frames, pipe.limits, context)
    fpt, t, s = plan.frames_per_token, len(joints), plan.before
    fixed = torch.zeros(plan.tokens, dtype=torch.long)
    fixed[:plan.new_start] = encode_span(pipe.vq_vae, clip_features(joints), t - s, s // fpt)
    out, windows = _generate(pipe, prompt, plan, fixed, joints, sampling)
    rows, moved = [], []
    for g in windows:
        k = _anchor(s)
        place = fit_placement(g[s - k:s], joints[t - k:], pin=k - 1)
        g = place.apply(g)
        middle = splice(g[s:], (joints[-2:], g[s - 2:s]), None, blend_frames, velocity)
        rows.append(np.concatenate([joints, middle]).astype(np.float32))
        moved.append({"generated": place.as_dict()})
    result = np.stack(rows)
    return EditResult("extend", prompt, result, out.tokens, plan, (t, t + new_frames), [(0, t, "input", 0)], moved,
                      _seams(result, [t], pipe.fps), blend_frames, out.seed, pipe.fps)



def run_edit(pipe: Any, request: EditRequest, callback: Any = None) -> EditResult:
    """An ``EditRequest`` (the add-on's, in process or through the worker's ``edit`` command): checked against
    ``pipe.limits``, then ``edit_motion`` or ``extend_motion``. ``callback(step, total)``: returning False
    cancels (``GenerationCancelled``)."""
    request.check(pipe.limits)
    sampling: Sampling = {"samples": request.samples, "seed": request.seed, "guidance": request.guidance,
                          "callback": callback}  # fmt: skip
    if request.scale is not None:
        sampling["scale"] = request.scale
    if request.steps is not None:
        sampling["steps"] = request.steps
    prompt = request.prompt.strip()
    if request.kind == "edit":
        return edit_motion(pipe, request.joints, request.begin, request.end, prompt, **sampling)
    return extend_motion(pipe, request.joints, request.new_frames, prompt, **sampling)
