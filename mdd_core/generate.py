"""``mdd generate``: text to motion with a pipeline folder (default: the embedded model in ``assets/``).

    mdd generate "a person walks forward and waves" --seconds 6 --samples 4 --scale 2.5 --seed 0 --out out/

writes, per sample ``i``, ``sample_{i:02d}.npy`` (joints (T, 22, 3), metres, Y up) and
``sample_{i:02d}.bvh``, plus ``preview.gif`` (all samples side by side; ``mp4`` needs ffmpeg),
``preview.png`` (a filmstrip) and ``generation.json`` (the request, settings, seed, files, tokens).

A timeline instead of one prompt (each segment >= 2 s, a multiple of 0.2 s):

    mdd generate --timeline "a person walks forward:10" "a person jumps:5" "a person sits down:15" --out out/
    mdd generate --timeline segments.tsv      # PROMPT<TAB>SECONDS per line, or a .json list

writes the same files over the whole timeline (the GIF shows the current segment's prompt under
each frame, the PNG one row per sample and segment) and ``timeline.json``: segment and window
boundaries in frames and seconds, the seam statistics, and physics metrics per window and segment
(floating, penetration, skating, jitter) with the windows that leave the floor.

Both build one ``GenerationRequest`` (``mdd_core.request``) and run it with ``run_request``, as the
worker and the add-on do. Everything is checked before the model loads (the request against the
limits in the model's JSON files, the output folder for writing, ffmpeg for mp4); the files are
written into a temporary folder inside ``--out`` and moved into place only when all of them are
complete. Errors are one line on stderr with exit code 2 (``mdd_core.cli``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from mdd_core.errors import CheckpointError
from mdd_core.io import atomic_path, atomic_write_text
from mdd_core.request import DEFAULT_OVERLAP_TOKENS, GenerationRequest, ModelLimits, parse_segment, read_segments
from mdd_core.resources import DEFAULT_MODEL_DIR, missing_default_model

FORMATS = ("npy", "bvh", "gif", "mp4", "png")
DEFAULT_FORMATS = "npy,bvh,gif"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("prompt_text", nargs="?", metavar="PROMPT", help="what the person does, in English")
    parser.add_argument("--prompt", help="the same as PROMPT")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL_DIR, help="pipeline folder (default: %(default)s)")
    length = parser.add_mutually_exclusive_group()
    length.add_argument("--seconds", "--length", dest="seconds", type=float, default=None,
                        help="length in seconds, rounded to whole tokens (0.2 s at 20 fps; default: 6); "
                             "longer than one window (9.8 s) is generated window by window")
    length.add_argument("--frames", type=int, default=None, help="length in frames instead: >= 40, a multiple of 4")
    parser.add_argument("--samples", type=int, default=1, help="number of samples, 1..64 (default: %(default)s)")
    parser.add_argument("--scale", type=float, default=None, help="guidance scale s of eq. 8 (default: the model's)")
    parser.add_argument("--steps", type=int, default=None, help="sampling steps 1..T (default: the model's)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    parser.add_argument("--guidance", choices=("probability", "log"), default=None,
                        help="guidance rule: the paper's (probability) or VQ-Diffusion's (log)")
    parser.add_argument("--out", type=Path, default=Path("outputs/generate"), help="output folder")
    parser.add_argument("--format", default=DEFAULT_FORMATS, help=f"comma list of {', '.join(FORMATS)} "
                                                                  "(default: %(default)s)")
    parser.add_argument("--timeline", nargs="+", metavar="SEGMENT",
                        help="segments PROMPT:SECONDS instead of one prompt, or one .json/.tsv file of them")
    parser.add_argument("--overlap", type=int, default=None,
                        help=f"tokens (4 frames) of each window fixed from the previous one (default: "
                             f"{DEFAULT_OVERLAP_TOKENS})")
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default: %(default)s)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _formats(text: str) -> list[str]:
    chosen = [f.strip().lower().lstrip(".") for f in text.split(",") if f.strip()]
    unknown = [f for f in chosen if f not in FORMATS]
    if not chosen or unknown:
        raise ValueError(f"--format {text!r}: choose from {', '.join(FORMATS)} (comma-separated)")
    if "mp4" in chosen:
        from mdd_core.export.preview import ffmpeg_executable

        if ffmpeg_executable() is None:
            raise ValueError("--format mp4 needs ffmpeg: pip install imageio-ffmpeg (or put ffmpeg on PATH), "
                             "or write a gif")
    return list(dict.fromkeys(chosen))


def _model_limits(model: Path) -> ModelLimits:
    """The model's limits from its JSON files (no torch): the request is checked before anything loads."""
    if not (model / "model_index.json").is_file():
        if model.resolve() == DEFAULT_MODEL_DIR.resolve():
            raise CheckpointError(missing_default_model(model))
        raise CheckpointError(f"{model / 'model_index.json'}: not a pipeline folder (model_index.json missing)")
    try:
        return ModelLimits.from_model_folder(model)
    except ValueError as exc:
        raise CheckpointError(str(exc)) from None


def _segments(items: list[str]) -> list[tuple[str, float]]:
    if len(items) == 1 and ":" not in items[0] and Path(items[0]).suffix.lower() in (".json", ".tsv", ".txt"):
        if not Path(items[0]).is_file():
            raise ValueError(f"--timeline {items[0]}: file not found")
        return read_segments(items[0])
    return [parse_segment(item) for item in items]


def build_request(args: argparse.Namespace, limits: ModelLimits) -> GenerationRequest:
    """The command line as a checked ``GenerationRequest``; errors name the flag."""
    options = {"samples": args.samples, "scale": args.scale, "steps": args.steps, "seed": args.seed,
               "overlap": args.overlap, "guidance": args.guidance}
    if args.timeline is not None:
        if args.prompt is not None or args.prompt_text is not None:
            raise ValueError("give either a prompt or --timeline, not both")
        if args.seconds is not None or args.frames is not None:
            raise ValueError("--timeline gives each segment's seconds; drop --seconds/--frames")
        try:
            request = GenerationRequest.from_segments(_segments(args.timeline), limits=limits, **options)
        except ValueError as exc:
            raise ValueError(f"--timeline: {exc}") from None
    else:
        if args.prompt is not None and args.prompt_text is not None:
            raise ValueError("give the prompt once: either PROMPT or --prompt")
        prompt = args.prompt if args.prompt is not None else args.prompt_text
        if prompt is None:
            raise ValueError("give a prompt, e.g. mdd generate \"a person walks forward\"")
        if not prompt.strip():
            raise ValueError("--prompt is empty; describe the motion, e.g. 'a person walks forward'")
        try:
            request = GenerationRequest.from_prompt(prompt, seconds=args.seconds, frames=args.frames, limits=limits,
                                                    **options)
        except ValueError as exc:
            raise ValueError(f"--{exc}" if str(exc).startswith(("seconds", "frames")) else str(exc)) from None
    try:
        return request.check(limits)
    except ValueError as exc:
        text = str(exc)
        flag = text.split(" ", 1)[0]
        raise ValueError(f"--{text}" if flag in options else text) from None


def _writable_folder(folder: Path) -> Path:
    """``folder`` made (when missing) and a temporary folder inside it, or one line saying why it cannot be."""
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"--out {folder}: exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix=".mdd-generate-", dir=folder))
    except OSError as exc:
        raise ValueError(f"--out {folder}: cannot write there ({exc.strerror or type(exc).__name__})") from None


@contextlib.contextmanager
def staged_output(out: str | Path) -> Iterator[tuple[Path, Path]]:
    """``(folder, tmp)``: ``--out`` checked writable and a temporary folder inside it for the files.

    The temporary folder always goes; on failure so does ``folder`` if this made it and it is empty."""
    folder = Path(out)
    created = not folder.exists()
    tmp = _writable_folder(folder)
    done = False
    try:
        yield folder, tmp
        done = True
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        if created and not done and folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()  # a failed run leaves no trace, not even the folder it made


def check_gif_budget(formats: list[str], frames: int, samples: int) -> None:
    """A GIF preview holds ``GIF_PANEL_FRAMES_LIMIT`` frames over all samples: refused before the model loads."""
    if "gif" in formats and frames * samples > GIF_PANEL_FRAMES_LIMIT:
        raise ValueError(f"--format gif: {samples} sample(s) x {frames} frames is more than a GIF preview holds "
                         f"({GIF_PANEL_FRAMES_LIMIT} frames in all); use png or mp4, or fewer samples")


def _save_npy(path: Path, array: np.ndarray) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.save(f, array)


def write_outputs(out, folder: Path, formats: list[str]) -> list[Path]:
    """Write the requested files for a ``GenerationResult``; returns their paths. One segment: the samples
    titled by the prompt; several: a band naming the current segment (GIF), a row per segment (PNG) and
    ``timeline.json``."""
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
    single = len(out.segments) == 1
    motions = list(out.joints)
    if single:
        titles = [f"{out.segments[0].prompt} [{i}]" for i in range(len(out))]
    else:
        summary = " | ".join(s.prompt for s in out.segments)
        titles = [f"sample {i}" for i in range(len(out))]
    if "gif" in formats:
        path = folder / "preview.gif"
        written.append(save_preview(path, motions, titles, fps=out.fps) if single
                       else save_timeline_gif(path, out, titles))
    if "mp4" in formats:
        written.append(save_preview(folder / "preview.mp4", motions,
                                    titles if single else [f"{t}: {summary}" for t in titles], fps=out.fps))
    if "png" in formats:
        if single:
            written.append(save_filmstrip(folder / "preview.png", motions, titles, fps=out.fps))
        else:  # one row per sample and segment
            rows, captions = [], []
            for i in range(len(out)):
                for label, s in zip(_segment_labels(out), out.segments, strict=True):
                    rows.append(out.joints[i, s.start_frame:s.end_frame])
                    captions.append(f"sample {i} {label}")
            written.append(save_filmstrip(folder / "preview.png", rows, captions, fps=out.fps))
    if not single:
        path = folder / "timeline.json"
        atomic_write_text(path, json.dumps(out.describe(), indent=1) + "\n")
        written.append(path)
    return written


def _move_into(tmp: Path, folder: Path) -> None:
    """Every complete file of ``tmp`` renamed into ``folder`` (the same file system), then ``tmp`` removed.

    Should a rename fail half-way, the files this call added are taken out again, so that the folder
    holds the whole set or none of it (a file it replaced from an earlier run is gone either way)."""
    added: list[Path] = []
    try:
        for path in sorted(tmp.iterdir()):
            target = folder / path.name
            new = not target.exists()
            os.replace(path, target)
            if new:
                added.append(target)
    except OSError:
        for target in added:
            target.unlink(missing_ok=True)
        raise
    tmp.rmdir()


def save_outputs(out, tmp: Path, folder: Path, formats: list[str], record: Callable[[list[Path]], dict]) -> list[Path]:
    """``write_outputs`` into ``tmp``, ``generation.json`` from ``record(files)``, then all moved into ``folder``.

    A full disk or a folder gone read-only is the user's to fix: one line naming ``--out``."""
    try:
        files = write_outputs(out, tmp, formats)
        atomic_write_text(tmp / "generation.json", json.dumps(record(files), indent=1) + "\n")
        _move_into(tmp, folder)
    except OSError as exc:
        raise ValueError(f"--out {folder}: writing the outputs failed ({exc.strerror or exc})") from None
    return files


def _record(model: Path, pipe, request: GenerationRequest, out, files: list[Path]) -> dict:
    """``generation.json`` of a generate run."""
    return {
        "prompt": request.name, "segments": [{"prompt": s.prompt, "seconds": s.seconds, "frames": s.frames}
                                             for s in out.segments],
        "model": str(model), "frames": out.total_frames, "fps": out.fps, "seconds": out.total_frames / out.fps,
        "samples": request.samples, "scale": pipe.sampling["scale"] if request.scale is None else request.scale,
        "steps": pipe.sampling["steps"] if request.steps is None else request.steps,
        "guidance": pipe.sampling["guidance"] if request.guidance is None else request.guidance,
        "overlap_tokens": out.overlap_tokens, "windows": len(out.windows), "seed": out.seed,
        "files": [p.name for p in files], "tokens": out.tokens.tolist(),
        "training_data": pipe.training_data,
    }  # fmt: skip


def run(args: argparse.Namespace) -> int:
    formats = _formats(args.format)
    model = Path(args.model)
    limits = _model_limits(model)
    request = build_request(args, limits)
    check_gif_budget(formats, request.frames, request.samples)
    with staged_output(args.out) as (folder, tmp):
        from mdd_core.pipeline import MDDPipeline, torch_device
        from mdd_core.timeline import floor_summary, run_request

        device = torch_device(args.device)
        pipe = MDDPipeline.from_pretrained(model, device=device)
        pipe.set_progress_bar_config(disable=args.quiet)
        out = run_request(pipe, request)
        files = save_outputs(out, tmp, folder, formats, lambda files: _record(model, pipe, request, out, files))
    names = [p.name for p in files]
    print(f"generate: {request.samples} sample(s) of {out.total_frames} frames ({out.total_frames / out.fps:g} s), "
          f"{len(out.segments)} segment(s) in {len(out.windows)} window(s) -> {folder} "
          f"({', '.join(names[:4])}{', ...' if len(names) > 4 else ''})")
    if out.seam_frames:
        worst = max((s.acceleration_ratio for row in out.seams for s in row), default=0.0)
        jumps = ", ".join(f"sample {i} at {f / out.fps:g} s" for i, f in out.jumps) or "none"
        print(f"seams: {len(out.seam_frames)} per sample, largest acceleration {worst:.2f}x the inside 95th "
              f"percentile; visible jumps: {jumps}")
        print(floor_summary(out))
    return 0


# ---------------------------------------------------------------------------
# The timeline preview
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
