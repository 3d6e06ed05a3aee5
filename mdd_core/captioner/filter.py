"""``mdd caption-filter``: keep the automatic captions whose MM-Dist to their motion is small; write a dataset.

::

    mdd caption-filter --captions captions.tsv --motions DATASET --evaluator runs/evaluator_cmu/evaluator \\
        --out AUTO_DATASET (--threshold TAU | [--percentile 90] --calibration CURATED [--calibration-split val])

MM-Dist of a pair is the Euclidean distance between the evaluator's text embedding of the caption and
its motion embedding of the clip (R§6: the per-pair quantity that MM-Dist averages). The motion is
fed as the evaluator protocol feeds a ground-truth crop, without the random parts: the first
⌊min(T, 196)/4⌋·4 frames, normalised with the evaluator's statistics, zero-padded to 196 frames.
Captions are tagged with the evaluator's POS tagger (``text.json``), as its training captions were.

The threshold tau is either absolute (``--threshold``) or calibrated: the ``--percentile`` (default
90) of MM-Dist over the matched pairs of a curated dataset's split (every caption of every item of
``--calibration-split``, default ``val``, with its own motion, sub-span captions with their spans).
A generated caption is kept when its MM-Dist <= tau, i.e. when it matches its motion at least as
well as that share of human captions match theirs.

The result is a HumanML3D-layout dataset with ``caption_kind`` ``automatic``: each clip that keeps
a caption is copied from ``--motions`` (features and joints, its split kept), the licence and
commercial-use flag carried over; ``wmc.json`` records tau, how it was chosen, the share kept and
every caption's MM-Dist and verdict.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from mdd_core.captioner.generate import read_captions_tsv
from mdd_core.data.humanml3d import SPLITS, Caption, DatasetInfo, DatasetWriter, HumanML3DFolder
from mdd_core.errors import DatasetError

MAX_MOTION_LEN = 196  # the evaluator protocol pads (and cuts) motions to this many frames


class PairScorer(Protocol):
    def clip_distances(self, features: np.ndarray, captions: Sequence[str],
                       tokens: Sequence[Sequence[str]] | None = None) -> np.ndarray: ...

    def tokens(self, caption: str) -> tuple[str, ...]: ...


class MMDistScorer:
    """MM-Dist of (motion, caption) pairs through a trained evaluator (``load_evaluator_bundle``)."""

    def __init__(self, bundle, device: str = "cpu") -> None:  # noqa: ANN001 - an EvaluatorBundle
        from mdd_core.data.pos import get_tagger

        self.evaluator = bundle.evaluator.to(device).eval()
        self.words = bundle.words
        self.tagger = get_tagger(bundle.tagger)

    @classmethod
    def from_folder(cls, folder: str | Path, device: str = "cpu") -> MMDistScorer:
        from mdd_core.evaluation.bundle import load_evaluator_bundle

        return cls(load_evaluator_bundle(folder, device=device), device=device)

    def tokens(self, caption: str) -> tuple[str, ...]:
        from mdd_core.data.pos import caption_tokens

        return tuple(caption_tokens(caption, self.tagger))

    @torch.no_grad()
    def motion_embedding(self, features: np.ndarray) -> torch.Tensor:
        ev = self.evaluator
        unit = ev.config.unit_length
        length = (min(len(features), MAX_MOTION_LEN) // unit) * unit
        if length < unit:
            raise ValueError(f"motion of {len(features)} frames: the evaluator needs at least {unit}")
        x = torch.zeros(1, MAX_MOTION_LEN, ev.config.dim_pose)
        x[0, :length] = ev.normalise(np.ascontiguousarray(features[:length])).cpu()
        return ev.embed_motion(x, torch.tensor([length]))[0]

    @torch.no_grad()
    def clip_distances(self, features: np.ndarray, captions: Sequence[str],
                       tokens: Sequence[Sequence[str]] | None = None) -> np.ndarray:
        """MM-Dist of each caption with the same motion (T, D); ``tokens`` ('word/POS') skip the tagger."""
        if not captions:
            return np.zeros(0)
        toks = [tuple(t) if t else self.tokens(c) for c, t in zip(captions, tokens or [()] * len(captions),
                                                                  strict=True)]
        word, pos, lens = self.words.batch(toks)
        text = self.evaluator.embed_text(word, pos, lens)
        motion = self.motion_embedding(features).to(text.device)
        return torch.linalg.vector_norm(text - motion[None], dim=-1).cpu().numpy().astype(np.float64)


@dataclasses.dataclass
class Threshold:
    value: float
    rule: str  # "absolute" or "percentile"
    percentile: float | None = None
    calibration: dict = dataclasses.field(default_factory=dict)  # dataset, split, pairs, mean, median


def matched_distances(scorer: PairScorer, folder: HumanML3DFolder, split: str = "val") -> np.ndarray:
    """MM-Dist of every (item, caption) pair of a curated split with the item's own motion."""
    out = []
    for item in folder.items(split):
        texts = [c.text for c in item.captions]
        out.append(scorer.clip_distances(item.motion, texts, [c.tokens for c in item.captions]))
    if not out:
        raise DatasetError(f"{folder.root}: split {split!r} has no items to calibrate the threshold on")
    return np.concatenate(out)


def calibrate_threshold(scorer: PairScorer, folder: HumanML3DFolder, percentile: float = 90.0,
                        split: str = "val") -> Threshold:
    """tau = the ``percentile`` of MM-Dist over a curated split's matched pairs."""
    if not 0.0 < percentile <= 100.0:
        raise ValueError(f"percentile must be in (0, 100], got {percentile}")
    d = matched_distances(scorer, folder, split)
    tau = float(np.percentile(d, percentile))
    return Threshold(tau, "percentile", percentile, {
        "dataset": str(folder.root), "split": split, "pairs": int(len(d)), "mean": float(d.mean()),
        "median": float(np.median(d)), "min": float(d.min()), "max": float(d.max())})


def _split_of(folder: HumanML3DFolder) -> dict[str, str]:
    split = {}
    for s in reversed(SPLITS):  # a clip listed twice takes its first split in train, val, test order
        if folder.has_split(s):
            split.update({c: s for c in folder.ids(s)})
    return split


def _joints(folder: HumanML3DFolder, clip_id: str, features: np.ndarray) -> np.ndarray:
    try:
        return folder.load_joints(clip_id)
    except DatasetError:
        from mdd_core.representation import features_to_joints

        return features_to_joints(features, folder.info.skeleton)


def build_automatic_dataset(captions: dict[str, list[str]], source: HumanML3DFolder, scorer: PairScorer,
                            threshold: Threshold, out: str | Path, *, overwrite: bool = False,
                            provenance: dict | None = None, all_train: bool = False) -> dict:
    """Score, filter and write the automatic-caption dataset; returns the summary (also in ``wmc.json``).

    Clips keep their split in ``source``; with ``all_train`` every kept clip goes to train (an
    auxiliary training corpus)."""
    if threshold.value != threshold.value:  # NaN
        raise ValueError("threshold: NaN")
    out = Path(out)
    missing = sorted(c for c in captions if not source.motion_path(c).is_file())
    if missing:
        raise DatasetError(f"{source.root}: {len(missing)} captioned clips have no motion (e.g. {missing[0]})")
    splits = _split_of(source)
    src = source.info
    records, kept_total, clips_kept = [], 0, 0
    info = DatasetInfo(
        name=out.name, skeleton=src.skeleton, fps=src.fps, source=src.source, caption_kind="automatic",
        licence=src.licence, commercial_use=src.commercial_use, acknowledgement=src.acknowledgement,
        sources=list(src.sources),
        description=f"Motions of {src.name} with machine captions kept when MM-Dist <= {threshold.value:.4g} "
                    f"({threshold.rule}); see wmc.json.",
    )
    writer = DatasetWriter(out, info, overwrite=overwrite)
    try:
        for clip_id, texts in captions.items():
            features = source.load_motion(clip_id)
            toks = [scorer.tokens(t) for t in texts]
            dist = scorer.clip_distances(features, texts, toks)
            keep = [Caption(t, tk) for t, tk, d in zip(texts, toks, dist, strict=True) if d <= threshold.value]
            records += [{"clip_id": clip_id, "caption": t, "mm_dist": round(float(d), 6),
                         "kept": bool(d <= threshold.value)} for t, d in zip(texts, dist, strict=True)]
            if keep:
                split = "train" if all_train else splits.get(clip_id, "train")
                writer.add(clip_id, features, _joints(source, clip_id, features), keep, split)
                kept_total += len(keep)
                clips_kept += 1
        if not kept_total:
            raise DatasetError(f"{out}: no caption has MM-Dist <= {threshold.value:.4g}; nothing to write")
        total = len(records)
        summary = {
            "source": src.source, "source_dataset": str(source.root), "threshold": dataclasses.asdict(threshold),
            "captions": total, "captions_kept": kept_total, "share_kept": kept_total / total,
            "clips": len(captions), "clips_kept": clips_kept,
            "mm_dist_mean": float(np.mean([r["mm_dist"] for r in records])),
            "mm_dist_kept_mean": float(np.mean([r["mm_dist"] for r in records if r["kept"]])),
            **(provenance or {}),
        }
        info.statistics = {k: summary[k] for k in ("captions", "captions_kept", "share_kept", "clips", "clips_kept")}
        info.statistics["threshold"] = threshold.value
        writer.finish({"wmc.json": json.dumps({**summary, "pairs": records}, indent=1, ensure_ascii=False) + "\n"})
    except BaseException:
        writer.abort()
        raise
    return summary


# -- command line ------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--captions", required=True, help="captions TSV from mdd caption")
    p.add_argument("--motions", required=True, help="the dataset whose clips were captioned (motions are copied)")
    p.add_argument("--evaluator", required=True, help="evaluator folder (mdd train-eval's OUT/evaluator)")
    p.add_argument("--out", required=True, help="the automatic-caption dataset to write")
    p.add_argument("--threshold", type=float, default=None, help="absolute MM-Dist threshold tau")
    p.add_argument("--percentile", type=float, default=90.0,
                   help="tau = this percentile of MM-Dist over --calibration's matched pairs (default 90)")
    p.add_argument("--calibration", default="", help="curated dataset to calibrate tau on (without --threshold)")
    p.add_argument("--calibration-split", default="val")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.add_argument("--device", default="cpu")


def run(args: argparse.Namespace) -> int:
    captions = read_captions_tsv(args.captions)
    source = HumanML3DFolder(args.motions)
    scorer = MMDistScorer.from_folder(args.evaluator, device=args.device)
    if args.threshold is not None:
        threshold = Threshold(float(args.threshold), "absolute")
    elif args.calibration:
        threshold = calibrate_threshold(scorer, HumanML3DFolder(args.calibration), args.percentile,
                                        args.calibration_split)
    else:
        raise ValueError("caption-filter: pass --threshold TAU or --calibration CURATED_DATASET (with --percentile)")
    provenance = {"captions_file": str(Path(args.captions).resolve()), "evaluator": str(Path(args.evaluator).resolve())}
    s = build_automatic_dataset(captions, source, scorer, threshold, args.out, overwrite=args.overwrite,
                                provenance=provenance)
    how = (f"{threshold.percentile:g}th percentile of {threshold.calibration['pairs']} matched pairs"
           if threshold.rule == "percentile" else "absolute")
    print(f"caption-filter: tau {threshold.value:.4f} ({how}); kept {s['captions_kept']}/{s['captions']} captions "
          f"({100 * s['share_kept']:.1f}%) of {s['clips_kept']}/{s['clips']} clips from {s['source']} -> {args.out}")
    return 0


__all__ = ["MMDistScorer", "Threshold", "matched_distances", "calibrate_threshold", "build_automatic_dataset",
           "add_arguments", "run"]
