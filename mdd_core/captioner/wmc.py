"""``mdd wmc``: build an automatic-caption dataset from a folder of motions in one command.

::

    mdd wmc --motions DATASET --captioner runs/captioner/captioner --evaluator runs/evaluator/evaluator \\
        --out AUTO_DATASET (--calibration CURATED [--percentile 90] | --threshold TAU) [--per-clip 5]

render (``python -m blender_addon.render``, frames as many as the captioner reads) -> caption
(:func:`caption_clips`, nucleus sampling) -> filter (:func:`build_automatic_dataset`, MM-Dist <= tau).
Working files go to ``--work`` (default ``AUTO_DATASET.work/``: ``frames/`` and ``captions.tsv``);
each stage resumes from them, so a rerun after an interruption redoes only what is missing.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mdd_core.captioner.render_cmd import render_command, run_render
from mdd_core.errors import MDDError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--motions", required=True, help="dataset of (uncaptioned) motions in HumanML3D layout")
    p.add_argument("--captioner", required=True, help="a captioner folder (caption-train's OUT/captioner)")
    p.add_argument("--evaluator", required=True, help="evaluator folder (mdd train-eval's OUT/evaluator)")
    p.add_argument("--out", required=True, help="the automatic-caption dataset to write")
    p.add_argument("--work", default="", help="working folder (default: OUT.work)")
    p.add_argument("--split", default="all", help="which clips of --motions: train, val, test or all")
    p.add_argument("--size", type=int, default=224, help="rendered frame size (default 224)")
    p.add_argument("--per-clip", type=int, default=5)
    p.add_argument("--top-p", type=float, default=0.9)
    p.add_argument("--temperature", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threshold", type=float, default=None, help="absolute MM-Dist threshold tau")
    p.add_argument("--percentile", type=float, default=90.0, help="tau percentile on --calibration's pairs")
    p.add_argument("--calibration", default="", help="curated dataset to calibrate tau on")
    p.add_argument("--calibration-split", default="val")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--device", default="cpu")
    p.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    from mdd_core.captioner.filter import MMDistScorer, Threshold, build_automatic_dataset, calibrate_threshold
    from mdd_core.captioner.generate import caption_clips, read_captions_tsv
    from mdd_core.captioner.model import MotionCaptioner
    from mdd_core.data.humanml3d import HumanML3DFolder

    if args.threshold is None and not args.calibration:
        raise ValueError("wmc: pass --threshold TAU or --calibration CURATED_DATASET (with --percentile)")
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise ValueError(f"--out {out}: already exists (pass --overwrite to replace it)")
    work = Path(args.work or f"{out}.work")
    source = HumanML3DFolder(args.motions)
    model = MotionCaptioner.from_pretrained(args.captioner, device=args.device)
    scorer = MMDistScorer.from_folder(args.evaluator, device=args.device)
    frames = work / "frames"
    status = run_render(render_command(str(source.root), str(frames), frames=model.config.num_frames,
                                       size=args.size, split=args.split, progress=not args.no_progress))
    if status != 0:
        raise MDDError(f"wmc: rendering {source.root} failed (exit status {status}); see the message above")
    clip_ids = _clips(source, args.split)
    done = {c for c in clip_ids if (frames / c / "frames.json").is_file()}
    captions_file = work / "captions.tsv"
    if captions_file.is_file() and set(read_captions_tsv(captions_file)) >= done:
        captions = read_captions_tsv(captions_file)
    else:
        captions = caption_clips(model, frames, captions_file, [c for c in clip_ids if c in done],
                                 per_clip=args.per_clip, top_p=args.top_p, temperature=args.temperature,
                                 seed=args.seed, progress=not args.no_progress)
    captions = {c: captions[c] for c in clip_ids if c in captions}
    if args.threshold is not None:
        threshold = Threshold(float(args.threshold), "absolute")
    else:
        threshold = calibrate_threshold(scorer, HumanML3DFolder(args.calibration), args.percentile,
                                        args.calibration_split)
    provenance = {"captioner": str(Path(args.captioner).resolve()), "evaluator": str(Path(args.evaluator).resolve()),
                  "sampling": {"per_clip": args.per_clip, "top_p": args.top_p, "temperature": args.temperature,
                               "seed": args.seed}}
    s = build_automatic_dataset(captions, source, scorer, threshold, out, overwrite=args.overwrite,
                                provenance=provenance)
    print(f"wmc: tau {threshold.value:.4f} ({threshold.rule}); kept {s['captions_kept']}/{s['captions']} captions "
          f"({100 * s['share_kept']:.1f}%) of {s['clips_kept']}/{s['clips']} clips from {s['source']} -> {out}")
    return 0


def _clips(source, split: str) -> list[str]:  # noqa: ANN001 - a HumanML3DFolder
    if split != "all":
        return source.ids(split)
    ids: list[str] = []
    for s in ("train", "val", "test"):
        if source.has_split(s):
            ids += source.ids(s)
    return list(dict.fromkeys(ids))
