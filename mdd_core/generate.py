"""``mdd generate``: text to motion with a pipeline folder (default: the embedded model in ``assets/``).

    mdd generate "a person walks forward and waves" --length 6 --samples 4 --scale 2.5 --seed 0 --out out/

writes, per sample ``i``, ``sample_{i:02d}.npy`` (joints (T, 22, 3), metres, Y up) and
``sample_{i:02d}.bvh``, plus ``preview.gif`` (all samples side by side; ``mp4`` needs ffmpeg),
``preview.png`` (a filmstrip) and ``generation.json`` (prompt, settings, seed, files, tokens).
Every file is written to a temporary name and renamed. Arguments are checked before the model
loads; errors are one line on stderr with exit code 2 (``mdd_core.cli``).

A timeline instead of one prompt (``mdd_core.timeline``; each segment >= 2 s, a multiple of 0.2 s):

    mdd generate --timeline "a person walks forward:10" "a person jumps:5" "a person sits down:15" --out out/
    mdd generate --timeline segments.tsv      # PROMPT<TAB>SECONDS per line, or a .json list

writes the same files over the whole timeline (the GIF shows the current segment's prompt under
each frame, the PNG one row per sample and segment) and ``timeline.json``: segment and window
boundaries in frames and seconds, the seam statistics, and physics metrics per window and segment
(floating, penetration, skating, jitter) with the windows that leave the floor.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from mdd_core.config import atomic_path, atomic_write_text
from mdd_core.errors import CheckpointError

DEFAULT_MODEL = Path(__file__).resolve().parent.parent / "assets" / "default_model"
FORMATS = ("npy", "bvh", "gif", "mp4", "png")
DEFAULT_FORMATS = "npy,bvh,gif"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("prompt_text", nargs="?", metavar="PROMPT", help="what the person does, in English")
    parser.add_argument("--prompt", help="the same as PROMPT")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="pipeline folder (default: %(default)s)")
    length = parser.add_mutually_exclusive_group()
    length.add_argument("--length", type=float, default=None, help="seconds, 2.0..9.8 at 20 fps (default: 6.0)")
    length.add_argument("--frames", type=int, default=None, help="frames instead: 40..196, a multiple of 4")
    parser.add_argument("--samples", type=int, default=1, help="number of samples, 1..64 (default: %(default)s)")
    parser.add_argument("--scale", type=float, default=None, help="guidance scale s of eq. 8 (default: the model's)")
    parser.add_argument("--steps", type=int, default=None, help="sampling steps 1..T (default: the model's, 100)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    parser.add_argument("--guidance", choices=("probability", "log"), default=None,
                        help="guidance rule: the paper's (probability) or VQ-Diffusion's (log)")
    parser.add_argument("--out", type=Path, default=Path("outputs/generate"), help="output folder")
    parser.add_argument("--format", default=DEFAULT_FORMATS, help=f"comma list of {', '.join(FORMATS)} "
                                                                  "(default: %(default)s)")
    parser.add_argument("--timeline", nargs="+", metavar="SEGMENT",
                        help="segments PROMPT:SECONDS instead of one prompt, or one .json/.tsv file of them")
    parser.add_argument("--overlap", type=int, default=None,
                        help="with --timeline: tokens (4 frames) fixed from the previous window "
                             "(default: 4)")
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default: %(default)s)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _formats(text: str) -> list[str]:
    chosen = [f.strip().lower().lstrip(".") for f in text.split(",") if f.strip()]
    unknown = [f for f in chosen if f not in FORMATS]
    if not chosen or unknown:
        raise ValueError(f"--format {text!r}: choose from {', '.join(FORMATS)} (comma-separated)")
    return list(dict.fromkeys(chosen))


def _check_arguments(args: argparse.Namespace) -> tuple[str, list[str]]:
    """Everything that can be checked without the model, with the flags' names (lengths need its fps)."""
    from mdd_core import pipeline as P

    if args.prompt is not None and args.prompt_text is not None:
        raise ValueError("give the prompt once: either PROMPT or --prompt")
    prompt = args.prompt if args.prompt is not None else args.prompt_text
    if prompt is None:
        raise ValueError("give a prompt, e.g. mdd generate \"a person walks forward\"")
    prompt = P.check_prompts(prompt, name="--prompt")[0]
    if args.length is not None and not (math.isfinite(args.length) and args.length > 0):
        raise ValueError(f"--length must be a positive number of seconds, got {args.length}")
    _check_sampling_arguments(args)
    return prompt, _formats(args.format)


def _check_sampling_arguments(args: argparse.Namespace) -> None:
    """--samples, --scale, --steps and --seed, shared by the single-prompt and the timeline paths."""
    from mdd_core import pipeline as P

    P.check_samples(args.samples, name="--samples")
    if args.scale is not None:
        P.check_scale(args.scale, name="--scale")
    if args.steps is not None and args.steps < 1:
        raise ValueError(f"--steps must be a whole number >= 1, got {args.steps}")
    P.check_seed(args.seed, name="--seed")


def _check_timeline_arguments(args: argparse.Namespace) -> tuple[list[tuple[str, float]], list[str]]:
    """--timeline's segments, parsed (their lengths are checked against the model once it is loaded)."""
    from mdd_core import timeline as TL

    if args.prompt is not None or args.prompt_text is not None:
        raise ValueError("give either a prompt or --timeline, not both")
    if args.length is not None or args.frames is not None:
        raise ValueError("--timeline gives each segment's seconds; drop --length/--frames")
    items = args.timeline
    if len(items) == 1 and ":" not in items[0] and Path(items[0]).suffix.lower() in (".json", ".tsv", ".txt"):
        if not Path(items[0]).is_file():
            raise ValueError(f"--timeline {items[0]}: file not found")
        segments = TL.read_segments(items[0])
    else:
        segments = [TL.parse_segment(item) for item in items]
    for i, (prompt, _seconds) in enumerate(segments):
        if not prompt.strip():
            raise ValueError(f"--timeline: segment {i + 1} ({prompt!r}, {_seconds:g} s): the prompt is empty")
    _check_sampling_arguments(args)
    formats = _formats(args.format)
    overlap = TL.DEFAULT_OVERLAP_TOKENS if args.overlap is None else args.overlap
    if overlap < 0:
        raise ValueError(f"--overlap must be a whole number of tokens >= 0, got {overlap}")
    args.overlap = overlap
    return segments, formats


def _frames(args: argparse.Namespace, pipe) -> int:
    """--frames or --length (seconds, default 6) as frames this model generates."""
    from mdd_core import pipeline as P

    limits = {"min_frames": pipe.min_frames, "max_frames": pipe.max_frames, "frames_per_token": pipe.frames_per_token}
    if args.frames is not None:
        return P.check_length(args.frames, name="--frames", **limits)
    seconds = 6.0 if args.length is None else args.length
    try:
        return P.frames_from_seconds(seconds, pipe.fps, name="--length", **limits)
    except ValueError as exc:
        hint = f" (for {int(seconds)} frames use --frames {int(seconds)})" if float(seconds).is_integer() else ""
        raise ValueError(f"{exc}{hint}") from None


def _save_npy(path: Path, array: np.ndarray) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.save(f, array)


def write_outputs(out, folder: Path, formats: list[str], prompt: str) -> list[Path]:
    """Write the requested files for an ``MDDOutput``; returns their paths."""
    from mdd_core.export.bvh import write_bvh
    from mdd_core.export.preview import save_filmstrip, save_preview

    folder.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    motions = [out.motion(i)[1] for i in range(len(out))]
    for i, joints in enumerate(motions):
        if "npy" in formats:
            path = folder / f"sample_{i:02d}.npy"
            _save_npy(path, joints.astype(np.float32))
            written.append(path)
        if "bvh" in formats:
            written.append(write_bvh(folder / f"sample_{i:02d}.bvh", joints, out.fps).path)
    titles = [f"{prompt} [{i}]" for i in range(len(motions))]
    for fmt in ("gif", "mp4"):
        if fmt in formats:
            written.append(save_preview(folder / f"preview.{fmt}", motions, titles, fps=out.fps))
    if "png" in formats:
        written.append(save_filmstrip(folder / "preview.png", motions, titles, fps=out.fps))
    return written


def _load_pipeline(args: argparse.Namespace):
    model = Path(args.model)
    index = model / "model_index.json"
    if not index.is_file():
        if model.resolve() == Path(DEFAULT_MODEL).resolve():
            raise CheckpointError(
                f"{index}: the embedded default model has not been trained yet, so there is nothing to "
                "generate with (train one with mdd train, or pass --model FOLDER)"
            )
        raise CheckpointError(f"{index}: not a pipeline folder (model_index.json missing)")
    from mdd_core.pipeline import MDDPipeline

    pipe = MDDPipeline.from_pretrained(model, device=args.device)
    pipe.set_progress_bar_config(disable=args.quiet)
    if args.steps is not None and args.steps > pipe.schedule.num_timesteps:
        raise ValueError(f"--steps must be 1..{pipe.schedule.num_timesteps} for this model, got {args.steps}")
    return pipe


def run(args: argparse.Namespace) -> int:
    if args.timeline is not None:
        return run_timeline(args)
    if args.overlap is not None:
        raise ValueError("--overlap goes with --timeline")
    prompt, formats = _check_arguments(args)
    model = Path(args.model)
    pipe = _load_pipeline(args)
    steps = args.steps
    frames = _frames(args, pipe)
    out = pipe(prompt, frames, samples=args.samples, scale=args.scale, steps=steps, seed=args.seed,
               guidance=args.guidance)
    files = write_outputs(out, Path(args.out), formats, prompt)
    record = {
        "prompt": prompt, "model": str(model), "frames": int(out.lengths[0]), "fps": out.fps,
        "seconds": float(out.lengths[0] / out.fps), "samples": args.samples,
        "scale": pipe.sampling["scale"] if args.scale is None else args.scale,
        "steps": pipe.sampling["steps"] if steps is None else steps,
        "guidance": pipe.sampling["guidance"] if args.guidance is None else args.guidance,
        "seed": out.seed, "files": [p.name for p in files], "tokens": out.tokens.tolist(),
        "training_data": pipe.training_data,
    }
    atomic_write_text(Path(args.out) / "generation.json", json.dumps(record, indent=1) + "\n")
    print(f"generate: {args.samples} sample(s) of {record['frames']} frames ({record['seconds']:g} s) -> {args.out} "
          f"({', '.join(p.name for p in files[:4])}{', ...' if len(files) > 4 else ''})")
    return 0


# ---------------------------------------------------------------------------
# Timelines
# ---------------------------------------------------------------------------

GIF_PANEL_FRAMES_LIMIT = 3000  # Pillow holds every GIF frame in memory: 30 s x 5 samples at 20 fps
CAPTION_BAND_PX = 26


def _segment_labels(out) -> list[str]:
    n = len(out.segments)
    return [f"[{k + 1}/{n}] {s.start_frame / out.fps:.1f}-{s.end_frame / out.fps:.1f} s: {s.prompt}"
            for k, s in enumerate(out.segments)]


def _fit(draw, text: str, font, width: float) -> str:
    if draw.textlength(text, font=font) <= width:
        return text
    while text and draw.textlength(text + "…", font=font) > width:
        text = text[:-1]
    return text.rstrip() + "…"


def save_timeline_gif(path: Path, out, titles: list[str]) -> Path:
    """The animated preview with the current segment's label in a band under every frame.

    Frames come from ``export.preview.render_frames`` (palette mode); the band is drawn in the
    frame's own palette: its most frequent index (the background) and its darkest used index (text).
    """
    from PIL import Image, ImageDraw, ImageFont

    from mdd_core.export.preview import render_frames

    labels = _segment_labels(out)
    frame_label = np.zeros(out.total_frames, dtype=np.int64)
    for k, s in enumerate(out.segments):
        frame_label[s.start_frame:s.end_frame] = k
    try:
        font = ImageFont.load_default(size=14)
    except (TypeError, OSError):  # Pillow without FreeType
        font = ImageFont.load_default()
    frames = render_frames(list(out.joints), titles, fps=out.fps, mode="P")
    first = next(frames)
    palette = first.getpalette()
    used = [i for _, i in sorted(first.getcolors(), reverse=True)]
    background = used[0]
    ink = min(used, key=lambda i: sum(palette[3 * i: 3 * i + 3]))

    def banded(t: int, frame) -> Image.Image:
        image = Image.new("P", (frame.width, frame.height + CAPTION_BAND_PX), background)
        image.putpalette(palette)
        image.paste(frame, (0, 0))
        draw = ImageDraw.Draw(image)
        draw.text((6, frame.height + 5), _fit(draw, labels[frame_label[t]], font, frame.width - 12), fill=ink,
                  font=font)
        return image

    def rest():
        for t, frame in enumerate(frames, start=1):
            yield banded(t, frame)

    with atomic_path(path) as tmp:
        banded(0, first).save(tmp, format="GIF", save_all=True, append_images=rest(),
                              duration=int(round(1000.0 / out.fps)), loop=0, optimize=False)
    return path


def write_timeline_outputs(out, folder: Path, formats: list[str]) -> list[Path]:
    """The single-prompt files for a ``TimelineOutput``, plus ``timeline.json``; returns their paths."""
    from mdd_core.export.bvh import write_bvh
    from mdd_core.export.preview import save_filmstrip, save_preview

    folder.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for i in range(len(out)):
        joints = out.motion(i)
        if "npy" in formats:
            path = folder / f"sample_{i:02d}.npy"
            _save_npy(path, joints.astype(np.float32))
            written.append(path)
        if "bvh" in formats:
            written.append(write_bvh(folder / f"sample_{i:02d}.bvh", joints, out.fps).path)
    titles = [f"sample {i}" for i in range(len(out))]
    if "gif" in formats:
        written.append(save_timeline_gif(folder / "preview.gif", out, titles))
    if "mp4" in formats:
        summary = " | ".join(s.prompt for s in out.segments)
        written.append(save_preview(folder / "preview.mp4", list(out.joints), [f"{t}: {summary}" for t in titles],
                                    fps=out.fps))
    if "png" in formats:  # one row per sample and segment
        rows, captions = [], []
        for i in range(len(out)):
            for label, s in zip(_segment_labels(out), out.segments, strict=True):
                rows.append(out.joints[i, s.start_frame:s.end_frame])
                captions.append(f"sample {i} {label}")
        written.append(save_filmstrip(folder / "preview.png", rows, captions, fps=out.fps))
    path = folder / "timeline.json"
    atomic_write_text(path, json.dumps(out.describe(), indent=1) + "\n")
    written.append(path)
    return written


def run_timeline(args: argparse.Namespace) -> int:
    from mdd_core import timeline as TL

    segments, formats = _check_timeline_arguments(args)
    pipe = _load_pipeline(args)
    try:
        parts = TL.check_segments(segments, pipe.fps, min_frames=pipe.min_frames,
                                  frames_per_token=pipe.frames_per_token)
    except ValueError as exc:
        raise ValueError(f"--timeline: {exc}") from None
    frames = parts[-1].end_frame
    if "gif" in formats and frames * args.samples > GIF_PANEL_FRAMES_LIMIT:
        raise ValueError(f"--format gif: {args.samples} sample(s) x {frames} frames is more than a GIF preview holds "
                         f"({GIF_PANEL_FRAMES_LIMIT} frames in all); use png or mp4, or fewer samples")
    limit = pipe.max_frames // pipe.frames_per_token - pipe.min_frames // pipe.frames_per_token
    if args.overlap > limit:
        raise ValueError(f"--overlap must be 0..{limit} tokens for this model, got {args.overlap}")
    out = TL.generate_timeline(pipe, segments, samples=args.samples, scale=args.scale, steps=args.steps,
                               seed=args.seed, overlap_tokens=args.overlap, guidance=args.guidance)
    folder = Path(args.out)
    files = write_timeline_outputs(out, folder, formats)
    steps = pipe.sampling["steps"] if args.steps is None else args.steps
    record = {
        "timeline": [{"prompt": s.prompt, "seconds": s.seconds} for s in out.segments], "model": str(args.model),
        "frames": out.total_frames, "fps": out.fps, "seconds": out.total_frames / out.fps, "samples": args.samples,
        "scale": pipe.sampling["scale"] if args.scale is None else args.scale, "steps": steps,
        "guidance": pipe.sampling["guidance"] if args.guidance is None else args.guidance,
        "overlap_tokens": out.overlap_tokens, "seed": out.seed, "files": [p.name for p in files],
        "tokens": out.tokens.tolist(), "training_data": pipe.training_data,
    }  # fmt: skip
    atomic_write_text(folder / "generation.json", json.dumps(record, indent=1) + "\n")
    worst = max((s.acceleration_ratio for row in out.seams for s in row), default=0.0)
    jumps = ", ".join(f"sample {i} at {f / out.fps:g} s" for i, f in out.jumps) or "none"
    print(f"generate: {args.samples} sample(s) of {out.total_frames} frames ({out.total_frames / out.fps:g} s), "
          f"{len(out.segments)} segment(s) in {len(out.windows)} window(s) -> {folder} "
          f"({', '.join(p.name for p in files[:4])}{', ...' if len(files) > 4 else ''})")
    print(f"seams: {len(out.seam_frames)} per sample, largest acceleration {worst:.2f}x the inside 95th percentile; "
          f"visible jumps: {jumps}")
    print(TL.floor_summary(out))
    return 0
