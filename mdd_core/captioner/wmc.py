"""``mdd wmc``: build an automatic-caption dataset from a folder of motions in one command.

::

    mdd wmc --motions DATASET_OR_MOCAP_FOLDER --captioner runs/captioner/captioner \\
        --evaluator runs/evaluator/evaluator --out AUTO_DATASET \\
        (--calibration CURATED [--percentile 90] | --threshold TAU) [--per-clip 5] [--out-split train]

``--motions`` is a HumanML3D-layout dataset or a folder of mocap files (BVH, ASF/AMC, optionally
``.xz``), which is first imported into ``WORK/motions`` (``mdd import``'s windows and mirrors; its
``--fps``, ``--licence``, ``--commercial`` and ``--subject-regex`` apply). ``--uncaptioned-by
humanml3d,kitml`` captions only the clips that have no caption of those origins in the dataset's
``captions.tsv`` (e.g. the CMU windows no human caption covers). ``--out-split train`` puts every
kept clip in the train split of the result (an auxiliary training corpus); the default keeps the
source's splits, so a curated test split never leaks into training.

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
    p.add_argument("action", nargs="?", choices=["build"], help="optional: `mdd wmc build ...` is `mdd wmc ...`")
    p.add_argument("--motions", required=True,
                   help="(uncaptioned) motions: a dataset in HumanML3D layout or a folder of mocap files")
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
    p.add_argument("--uncaptioned-by", default="",
                   help="comma-separated caption origins (captions.tsv): caption only clips with none of them")
    p.add_argument("--out-split", choices=("keep", "train"), default="keep",
                   help="splits of the result: the source's (default) or every clip in train")
    p.add_argument("--fps", type=float, default=None, help="mocap folder: true frame rate of the files")
    p.add_argument("--licence", default="unknown", help="mocap folder: licence of the motion data")
    p.add_argument("--commercial", action="store_true", help="mocap folder: the licence allows commercial use")
    p.add_argument("--subject-regex", default=r"^([^_]+)", help="mocap folder: subject = group 1 on the file name")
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
    source = HumanML3DFolder(_motions_dataset(args, work))
    model = MotionCaptioner.from_pretrained(args.captioner, device=args.device)
    scorer = MMDistScorer.from_folder(args.evaluator, device=args.device)
    frames = work / "frames"
    clip_ids = _clips(source, args.split)
    if args.uncaptioned_by:
        clip_ids = without_captions_of(source, clip_ids, [o.strip() for o in args.uncaptioned_by.split(",")])
        if not clip_ids:
            raise ValueError(f"--uncaptioned-by {args.uncaptioned_by}: every clip of {source.root} has such a caption")
    work.mkdir(parents=True, exist_ok=True)
    selection = work / "clips.txt"
    selection.write_text("".join(f"{c}\n" for c in clip_ids), encoding="utf-8")
    status = run_render(render_command(str(source.root), str(frames), frames=model.config.num_frames,
                                       size=args.size, split=args.split, clips=str(selection),
                                       progress=not args.no_progress))
    if status != 0:
        raise MDDError(f"wmc: rendering {source.root} failed (exit status {status}); see the message above")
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
    provenance["selection"] = {"split": args.split, "uncaptioned_by": args.uncaptioned_by,
                               "out_split": args.out_split}
    s = build_automatic_dataset(captions, source, scorer, threshold, out, overwrite=args.overwrite,
                                provenance=provenance, all_train=args.out_split == "train")
    print(f"wmc: tau {threshold.value:.4f} ({threshold.rule}); kept {s['captions_kept']}/{s['captions']} captions "
          f"({100 * s['share_kept']:.1f}%) of {s['clips_kept']}/{s['clips']} clips from {s['source']} -> {out}")
    return 0


def _motions_dataset(args: argparse.Namespace, work: Path) -> Path:
    """``--motions`` as a dataset folder: itself, or its mocap files imported into ``WORK/motions``."""
    motions = Path(args.motions)
    if not motions.exists():
        raise ValueError(f"--motions {motions}: not found")
    if (motions / "new_joint_vecs").is_dir():
        return motions
    imported = work / "motions"
    if (imported / "new_joint_vecs").is_dir():  # imported by an earlier, interrupted run
        return imported
    from mdd_core.data import import_cmd

    if not import_cmd.find_mocap_files([motions]):
        raise ValueError(f"--motions {motions}: neither a HumanML3D-layout dataset nor a folder with mocap files "
                         "(.bvh, .amc, optionally .xz)")
    work.mkdir(parents=True, exist_ok=True)
    # Parse through the importer's own parser, so that every import option gets its default.
    parser = argparse.ArgumentParser(prog="mdd import")
    import_cmd.add_arguments(parser)
    import_args = parser.parse_args([str(motions), "--out", str(imported), "--name", f"{motions.name}_motions",
                                     "--caption-kind", "automatic", "--licence", args.licence,
                                     "--subject-regex", args.subject_regex])
    import_args.fps = args.fps
    import_args.commercial = args.commercial
    import_cmd.run(import_args)
    return imported


def without_captions_of(source, clip_ids: list[str], origins: list[str]) -> list[str]:  # noqa: ANN001
    """The clips of ``clip_ids`` none of whose captions has one of ``origins`` (read from captions.tsv)."""
    from mdd_core.captioner.evaluate import caption_origins

    table = caption_origins(source)
    if table is None:
        raise ValueError(f"--uncaptioned-by: {source.root / 'captions.tsv'} not found (the dataset records no "
                         "caption origins)")
    covered = {clip for clip, rows in table.items() if any(origin in origins for origin, _ in rows)}
    return [c for c in clip_ids if c not in covered]


def _clips(source, split: str) -> list[str]:  # noqa: ANN001 - a HumanML3DFolder
    if split != "all":
        return source.ids(split)
    ids: list[str] = []
    for s in ("train", "val", "test"):
        if source.has_split(s):
            ids += source.ids(s)
    return list(dict.fromkeys(ids))
