"""``mdd caption-train``: tune the motion captioner on rendered frames of curated clips and their captions.

::

    python -m blender_addon.render CURATED --out FRAMES           # once: frames of every clip
    mdd caption-train --frames FRAMES --dataset CURATED --out runs/captioner [--preset tiny] [--resume]
    mdd caption-train ... --preset paper --blip2 /path/to/blip2-opt-2.7b   # the paper's BLIP-2 (GPU)

Items are (clip, whole-clip caption) pairs of the train split; each step draws a batch from an
epoch permutation (:class:`EpochSampler`: a function of the step, so resume is exact). The loss is
the language model's next-token loss on the caption (paper eq. 6); validation is the same loss on
fixed val batches. The shared loop runs it: AdamW, warm-up + cosine decay, gradient clipping,
checkpoints in ``OUT/checkpoints``, ``OUT/metrics.jsonl``. ``OUT/captioner`` (``save_pretrained``)
is the result; the tiny preset's word-level tokenizer is built from the train captions once and kept
in ``OUT/tokenizer`` so a resumed run uses the same one. The options and flags are in
``train_options.py``, the best-validation copy in ``train_best.py``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from mdd_core.captioner.data import CaptionPairs, augment_frames
from mdd_core.captioner.model import (
    CaptionerConfig,
    MotionCaptioner,
    build_word_tokenizer,
    load_pretrained_tokenizer,
)
from mdd_core.captioner.train_best import BEST, best, save_best
from mdd_core.captioner.train_options import PRESETS, CaptionTrainOptions, add_arguments, check_out
from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.errors import DatasetError
from mdd_core.io import atomic_write_text
from mdd_core.training import ddp
from mdd_core.training.loop import LoopConfig, fit
from mdd_core.training.sampler import EpochSampler, shard


def build_model(opts: CaptionTrainOptions, train: CaptionPairs | None, out: Path) -> MotionCaptioner:
    """The preset's captioner, seeded; the tiny tokenizer comes from ``OUT/tokenizer`` or the train captions."""
    from transformers import AutoTokenizer

    torch.manual_seed(opts.seed)
    if opts.preset == "paper":
        config = CaptionerConfig.paper(opts.blip2, num_frames=opts.num_frames)
        config.crop, config.itc_weight = opts.crop, opts.itc_weight
        return MotionCaptioner(config, AutoTokenizer.from_pretrained(opts.blip2))
    if opts.preset == "minilm":
        config = CaptionerConfig.minilm(num_frames=opts.num_frames, image_size=opts.image_size, width=opts.width,
                                        layers=opts.layers, patch_size=opts.patch_size, crop=opts.crop)
        config.itc_weight = opts.itc_weight
        tokenizer = load_pretrained_tokenizer(config.pretrained_language_model)
        return MotionCaptioner(config, tokenizer)
    tok_dir = out / "tokenizer"
    if tok_dir.is_dir():
        tokenizer = AutoTokenizer.from_pretrained(str(tok_dir))
    else:
        if train is None:
            raise ValueError("build_model: the tiny preset needs the train captions to build its tokenizer")
        tokenizer = build_word_tokenizer([t for texts in train.captions for t in texts])
        tokenizer.save_pretrained(str(tok_dir))
    config = CaptionerConfig.tiny(len(tokenizer), num_frames=opts.num_frames, image_size=opts.image_size,
                                  width=opts.width, layers=opts.layers, patch_size=opts.patch_size, crop=opts.crop)
    config.itc_weight = opts.itc_weight
    return MotionCaptioner(config, tokenizer)


def train_captioner(opts: CaptionTrainOptions, out: str | Path, *, resume: bool = False, device: str | None = None,
                    progress: bool = True, stop_after: int | None = None, resume_intact: bool = False) -> dict:
    """Train, then write ``OUT/captioner`` and ``OUT/training.json``; returns the summary."""
    out = Path(out)
    with ddp.session(device) as info:
        if info.is_main:
            check_out(opts, out, resume)
        ddp.barrier(info)
        dataset = HumanML3DFolder(opts.dataset)
        size = opts.image_size
        if opts.preset == "paper":
            size = CaptionerConfig.paper(opts.blip2, num_frames=opts.num_frames).image_size
        train = CaptionPairs.load(opts.frames, dataset, "train", opts.num_frames, size, opts.crop)
        try:
            val = CaptionPairs.load(opts.frames, dataset, "val", opts.num_frames, size, opts.crop)
        except DatasetError:
            val = None
        model = build_model(opts, train, out)
        c = model.config
        if opts.batch_size % info.world_size:
            raise ValueError(f"--batch-size {opts.batch_size} must divide among {info.world_size} processes")
        sampler = EpochSampler(len(train), opts.batch_size, opts.seed)

        def get_batch(step: int) -> tuple[torch.Tensor, list[str]]:
            idx = shard(sampler.indices(step), info.rank, info.world_size)
            frames, texts = train.batch(idx, c.image_mean, c.image_std)
            if opts.augment:  # seeded by the step and rank: resume stays exact
                frames = augment_frames(frames, torch.Generator().manual_seed(opts.seed * 1_000_003 + step * 64
                                                                              + info.rank))
            return frames.to(info.device), texts

        def loss_fn(m: torch.nn.Module, batch: tuple[torch.Tensor, list[str]]):  # noqa: ANN202
            parts = m.training_losses(*batch)
            return parts["total"], {("loss" if k == "total" else k): v.detach() for k, v in parts.items()}

        val_batches = []
        if val is not None:
            order = np.random.default_rng([opts.seed, 2]).permutation(len(val))[: 8 * opts.batch_size]
            val_batches = [order[k : k + opts.batch_size] for k in range(0, len(order), opts.batch_size)]

        def validate(m: MotionCaptioner, step: int) -> dict[str, float]:
            losses = [float(m(*_to(val.batch(b, c.image_mean, c.image_std), info.device))) for b in val_batches]
            val_loss = float(np.mean(losses))
            if opts.select == "val_loss" and info.is_main and val_loss < best(out)[1]:
                save_best(m, out, step, val_loss)
            return {"val_loss": val_loss}

        loop = LoopConfig(total_steps=opts.steps, lr=opts.lr, betas=(0.9, 0.999), weight_decay=opts.weight_decay,
                          schedule="cosine", warmup_steps=opts.warmup_steps, min_lr=opts.lr * 0.05,
                          grad_clip=opts.grad_clip, log_every=min(50, opts.steps), val_every=opts.val_every,
                          ckpt_every=min(opts.ckpt_every, opts.steps), seed=opts.seed, progress=progress)
        result = fit(model, loss_fn, get_batch, loop, out, info=info,
                     validate=validate if val_batches else None, resume=resume, stop_after=stop_after,
                     resume_intact=resume_intact)
        summary = {"step": result.step, "interrupted": result.interrupted, "metrics": result.metrics,
                   "train_pairs": len(train), "train_clips": len(train.clip_ids),
                   "val_pairs": len(val) if val is not None else 0,
                   "parameters": sum(p.numel() for p in model.parameters()),
                   "trainable": sum(p.numel() for p in model.parameters() if p.requires_grad)}
        if info.is_main and not result.interrupted and result.step >= opts.steps:
            best_step, best_loss = best(out)
            if opts.select == "val_loss" and best_step >= 0:
                summary["selected"] = {"step": best_step, "val_loss": best_loss}
                MotionCaptioner.from_pretrained(out / BEST).save_pretrained(out / "captioner")
            else:
                model.save_pretrained(out / "captioner")
            atomic_write_text(out / "training.json", json.dumps(summary, indent=2) + "\n")
        return summary


def _to(batch: tuple[torch.Tensor, list[str]], device: torch.device) -> tuple[torch.Tensor, list[str]]:
    return batch[0].to(device), batch[1]


def run(args: argparse.Namespace) -> int:
    summary = train_captioner(CaptionTrainOptions.from_args(args), args.out,
                              resume=args.resume or args.resume_intact, resume_intact=args.resume_intact,
                              device=args.device, progress=not args.no_progress)
    if summary["interrupted"]:
        print(f"caption-train: stopped at step {summary['step']}; continue with --resume")
        return 130
    val = summary["metrics"].get("val_loss")
    print(f"caption-train: captioner in {Path(args.out) / 'captioner'} after {summary['step']} steps "
          f"({summary['train_pairs']} pairs of {summary['train_clips']} clips"
          + (f"; val loss {val:.3f})" if val is not None else ")"))
    return 0


__all__ = ["BEST", "PRESETS", "CaptionTrainOptions", "build_model", "train_captioner", "add_arguments", "run"]
