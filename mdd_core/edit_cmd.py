"""``mdd edit``, ``mdd inbetween``, ``mdd extend``: change real motion with text (issue 20, ``mdd_core.editing``).

    mdd edit take.bvh --range 2:5 --prompt "a person jumps" --out out/        # 2 s .. 5 s regenerated
    mdd edit clip.npy --range 40f:100f --prompt "a person waves" --out out/   # frames instead of seconds
    mdd inbetween a.bvh b.npy --seconds 2 --prompt "a person turns around" --out out/
    mdd extend take.bvh --seconds 3 --prompt "a person sits down" --out out/

INPUT, A and B are joints (``.npy``, (T, 22, 3), metres, Y up, 20 fps: what ``mdd generate``
writes) or any file the mocap importer reads (BVH, ASF/AMC, plain or ``.xz``). The output has the
input's own frames outside the generated part: before it exactly, after it moved rigidly (about Y,
in XZ) to continue from where the generated root ends. Each sample is written as ``mdd generate``
writes them (``sample_XX.npy``, ``.bvh``, ``preview.gif``; ``--format``), with ``generation.json``
recording the input, the range, the frames kept and generated, the blend margin and the seam
statistics at the borders. Clips longer than one window (9.8 s) are edited in one window around the
range (the range plus 0.8 s of context on each side must fit in it).

Everything is checked before the model loads (the arguments, the inputs, the range against the clip,
the output folder); the files are written into a temporary folder and moved into place when complete.
Errors are one line on stderr with exit code 2 (``mdd_core.cli``).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from mdd_core.editing import (
    BLEND_FRAMES,
    EditResult,
    frames_of_seconds,
    parse_range,
    plan_edit,
    plan_extend,
    plan_inbetween,
    read_motion,
)
from mdd_core.generate import (
    DEFAULT_FORMATS,
    FORMATS,
    _formats,
    _model_limits,
    check_gif_budget,
    save_outputs,
    staged_output,
)
from mdd_core.request import ModelLimits
from mdd_core.resources import DEFAULT_MODEL_DIR
from mdd_core.validation import check_samples, check_scale, check_seed, check_steps


def _common(parser: argparse.ArgumentParser, out: str) -> None:
    parser.add_argument("--prompt", help="what the person does in the generated part, in English")
    parser.add_argument("--samples", type=int, default=1, help="number of samples, 1..64 (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    parser.add_argument("--scale", type=float, default=None, help="guidance scale s of eq. 8 (default: the model's)")
    parser.add_argument("--steps", type=int, default=None, help="sampling steps 1..T (default: the model's)")
    parser.add_argument("--guidance", choices=("probability", "log"), default=None, help="guidance rule")
    parser.add_argument("--blend", type=int, default=BLEND_FRAMES,
                        help="frames over which each border's offset fades inside the generated part "
                             "(default: %(default)s, measured: README)")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL_DIR, help="pipeline folder (default: %(default)s)")
    parser.add_argument("--out", type=Path, default=Path(out), help="output folder (default: %(default)s)")
    parser.add_argument("--format", default=DEFAULT_FORMATS,
                        help=f"comma list of {', '.join(FORMATS)} (default: %(default)s)")
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default: %(default)s)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def add_edit_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", nargs="?", metavar="INPUT", help="joints .npy (T, 22, 3) or a mocap file")
    parser.add_argument("--range", dest="range_text", metavar="START:END",
                        help="the part to regenerate, in seconds (2:5.5) or frames (40f:110f); END empty: the end")
    _common(parser, "outputs/edit")


def add_inbetween_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("a", nargs="?", metavar="A", help="the motion before (joints .npy or a mocap file)")
    parser.add_argument("b", nargs="?", metavar="B", help="the motion after")
    parser.add_argument("--seconds", type=float, default=None, help="length of the transition (whole 0.2 s)")
    _common(parser, "outputs/inbetween")


def add_extend_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", nargs="?", metavar="INPUT", help="joints .npy (T, 22, 3) or a mocap file")
    parser.add_argument("--seconds", type=float, default=None, help="length of the new part (whole 0.2 s)")
    _common(parser, "outputs/extend")


# ---------------------------------------------------------------------------
# Checks before the model loads
# ---------------------------------------------------------------------------


def _flag(call, *args: Any) -> Any:
    """``call(*args)``, its ValueError's first word (the argument's name) given the flag's dashes."""
    try:
        return call(*args)
    except ValueError as exc:
        raise ValueError(f"--{exc}") from None


def _sampling(args: argparse.Namespace, limits: ModelLimits) -> dict[str, Any]:
    if args.prompt is None:
        raise ValueError("give --prompt, e.g. --prompt \"a person jumps\"")
    if not args.prompt.strip():
        raise ValueError("--prompt is empty; describe the motion, e.g. 'a person walks forward'")
    if args.blend < 0:
        raise ValueError(f"--blend must be a whole number of frames >= 0, got {args.blend}")
    sampling = {"samples": _flag(check_samples, args.samples), "seed": _flag(check_seed, args.seed),
                "guidance": args.guidance}
    if args.scale is not None:
        sampling["scale"] = _flag(check_scale, args.scale)
    if args.steps is not None:
        sampling["steps"] = _flag(check_steps, args.steps, limits.num_timesteps)
    return sampling


def _input(path: str | None, what: str) -> Any:
    if path is None:
        raise ValueError(f"give {what} (joints .npy (T, 22, 3) or a BVH / ASF-AMC file)")
    return read_motion(path)


def _seconds(args: argparse.Namespace, limits: ModelLimits) -> int:
    if args.seconds is None:
        raise ValueError("give --seconds, the length of the generated part")
    return _flag(frames_of_seconds, args.seconds, limits)


# ---------------------------------------------------------------------------
# Running
# ---------------------------------------------------------------------------


def _run(args: argparse.Namespace, kind: str) -> int:
    formats = _formats(args.format)
    model = Path(args.model)
    limits = _model_limits(model)
    sampling = _sampling(args, limits)
    prompt = args.prompt.strip()
    if kind == "edit":
        joints = _input(args.input, "INPUT")
        begin, end = _flag(parse_range, args.range_text, limits.fps) if args.range_text else (None, None)
        if begin is None:
            raise ValueError("give --range START:END, the part to regenerate (seconds, or frames with f: 40f:100f)")
        plan = _flag(plan_edit, len(joints), begin, end, limits)
        inputs, total = {"input": str(args.input)}, len(joints)
    elif kind == "inbetween":
        a, b = _input(args.a, "A"), _input(args.b, "B")
        new_frames = _seconds(args, limits)
        plan = _flag(plan_inbetween, len(a), len(b), new_frames, limits)
        inputs, total = {"A": str(args.a), "B": str(args.b)}, len(a) + new_frames + len(b)
    else:
        joints = _input(args.input, "INPUT")
        new_frames = _seconds(args, limits)
        plan = _flag(plan_extend, len(joints), new_frames, limits)
        inputs, total = {"input": str(args.input)}, len(joints) + new_frames
    check_gif_budget(formats, total, sampling["samples"])
    with staged_output(args.out) as (folder, tmp):
        from mdd_core.editing import edit_motion, extend_motion, inbetween_motion
        from mdd_core.pipeline import MDDPipeline, torch_device

        pipe = MDDPipeline.from_pretrained(model, device=torch_device(args.device))
        pipe.set_progress_bar_config(disable=args.quiet)
        options = {"blend_frames": args.blend, **sampling}
        if kind == "edit":
            out = edit_motion(pipe, joints, plan.begin, plan.end, prompt, **options)
        elif kind == "inbetween":
            out = inbetween_motion(pipe, a, b, new_frames, prompt, **options)
        else:
            out = extend_motion(pipe, joints, new_frames, prompt, **options)
        files = save_outputs(out, tmp, folder, formats,
                             lambda files: _record(out, pipe, model, inputs, sampling, [p.name for p in files]))
    print(_summary(out, folder, [p.name for p in files]))
    return 0


def _record(out: EditResult, pipe: Any, model: Path, inputs: dict[str, str], sampling: dict[str, Any],
            files: list[str]) -> dict[str, Any]:
    """``generation.json``: the keys ``mdd generate`` writes, the inputs, and what was kept and generated."""
    return {
        "command": out.kind, "prompt": out.prompt, **inputs, "model": str(model), "frames": out.total_frames,
        "fps": out.fps, "seconds": out.total_frames / out.fps, "samples": len(out),
        **{k: pipe.sampling[k] if sampling.get(k) is None else sampling[k] for k in ("scale", "steps", "guidance")},
        "seed": out.seed, "files": files, "tokens": out.tokens.tolist(), "training_data": pipe.training_data,
        "edit": out.describe(),
    }  # fmt: skip


def _summary(out: EditResult, folder: Path, names: list[str]) -> str:
    a, b = out.generated
    worst = max((s.acceleration_ratio for row in out.seams for s in row), default=0.0)
    jumps = ", ".join(f"sample {i} at {f / out.fps:g} s" for i, f in out.jumps) or "none"
    window = ""
    if out.kind == "edit" and out.plan.frames < out.total_frames - out.plan.frames_per_token:
        w = out.plan.start
        window = (f"\nwindow: the clip is longer than one window; frames {w}-{w + out.plan.frames} "
                  f"({w / out.fps:g}-{(w + out.plan.frames) / out.fps:g} s) around the range were encoded and sampled")
    return (f"{out.kind}: {len(out)} sample(s) of {out.total_frames} frames ({out.total_frames / out.fps:g} s); "
            f"frames {a}-{b} ({a / out.fps:g}-{b / out.fps:g} s) generated from {out.prompt!r}, "
            f"{sum(e - s for s, e, _, _ in out.kept)} kept -> {folder} ({', '.join(names[:4])}"
            f"{', ...' if len(names) > 4 else ''})\n"
            f"borders: largest acceleration {worst:.2f}x the 95th percentile of the other frames "
            f"(blend over {out.blend_frames} frames); visible jumps: {jumps}{window}")


def run_edit(args: argparse.Namespace) -> int:
    return _run(args, "edit")


def run_inbetween(args: argparse.Namespace) -> int:
    return _run(args, "inbetween")


def run_extend(args: argparse.Namespace) -> int:
    return _run(args, "extend")
