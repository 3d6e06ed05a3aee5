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
in ``OUT/tokenizer`` so a resumed run uses the same one.
"""

from __future__ import annotations

import argparse
import dataclasses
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
from mdd_core.config import ConfigBase
from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.errors import DatasetError
from mdd_core.io import atomic_folder, atomic_write_text
from mdd_core.training import ddp
from mdd_core.training.loop import LoopConfig, fit
from mdd_core.training.options import options_from_args
from mdd_core.training.sampler import EpochSampler, shard

PRESETS = ("tiny", "minilm", "paper")


@dataclasses.dataclass
class CaptionTrainOptions(ConfigBase):
    """What decides the trained captioner (``OUT/options.json``; a resume must match it but for ``steps``)."""

    frames: str = ""
    dataset: str = ""
    preset: str = "tiny"
    blip2: str = ""  # the paper preset's BLIP-2 folder
    num_frames: int = 8
    image_size: int = 64  # tiny and minilm presets; the paper preset uses BLIP-2's 224
    width: int = 128  # tiny and minilm: vision encoder and Q-Former width (tiny: the language model's too)
    patch_size: int = 16  # tiny and minilm: the vision encoder's patch size
    crop: float = 1.0  # tiny and minilm: central share of each rendered frame (the body is at the centre)
    layers: int = 2  # tiny and minilm: layers of the vision encoder and Q-Former (tiny: the language model's too)
    steps: int = 3000
    batch_size: int = 16
    lr: float = 5e-4
    warmup_steps: int = 200
    weight_decay: float = 0.05
    grad_clip: float = 1.0
    val_every: int = 250
    ckpt_every: int = 1000  # decides only how much a crash loses, so a resume may change it
    select: str = "last"  # "val_loss": OUT/captioner is the weights of the lowest validation loss
    augment: bool = False  # random zoom/shift of each training clip's frames (data.augment_frames)
    itc_weight: float = 0.0  # tiny and minilm: weight of BLIP-2's contrastive loss on the Q-Former (0: off)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {PRESETS}, got {self.preset!r}")
        if self.preset == "paper" and not self.blip2:
            raise ValueError("the paper preset needs --blip2 FOLDER (BLIP-2 ViT-G + OPT-2.7B weights)")
        if self.select not in ("last", "val_loss"):
            raise ValueError(f"select must be 'last' or 'val_loss', got {self.select!r}")
        if self.steps < 1 or self.batch_size < 1 or self.ckpt_every < 1:
            raise ValueError("steps, batch_size and ckpt_every must be >= 1")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> CaptionTrainOptions:
        """The options of parsed :func:`add_arguments` flags (paths made absolute)."""
        def resolved(path: str) -> str:
            return str(Path(path).resolve()) if path else ""

        return options_from_args(cls, args, frames=resolved(args.frames), dataset=resolved(args.dataset),
                                 blip2=resolved(args.blip2))


def _check_out(opts: CaptionTrainOptions, out: Path, resume: bool) -> None:
    saved = out / "options.json"
    if resume and saved.is_file():
        old, new = CaptionTrainOptions.load(saved).to_dict(), opts.to_dict()
        changed = sorted(k for k in new if k not in ("steps", "ckpt_every") and old.get(k) != new[k])
        if changed:
            raise ValueError(f"--resume: {out} was trained with other options ({', '.join(changed)}); "
                             "only --steps and --ckpt-every may change")
    elif out.exists() and any(out.iterdir()):
        raise ValueError(f"--out {out}: not empty; pass --resume to continue that run, or choose another folder")
    out.mkdir(parents=True, exist_ok=True)
    opts.save(saved)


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
            _check_out(opts, out, resume)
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
            if opts.select == "val_loss" and info.is_main and val_loss < _best(out)[1]:
                _save_best(m, out, step, val_loss)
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
            best_step, best_loss = _best(out)
            if opts.select == "val_loss" and best_step >= 0:
                summary["selected"] = {"step": best_step, "val_loss": best_loss}
                MotionCaptioner.from_pretrained(out / BEST).save_pretrained(out / "captioner")
            else:
                model.save_pretrained(out / "captioner")
            atomic_write_text(out / "training.json", json.dumps(summary, indent=2) + "\n")
        return summary


BEST = "best_val_loss"  # OUT/best_val_loss: the captioner at the lowest validation loss so far (--select val_loss)


def _best(out: Path) -> tuple[int, float]:
    """(step, validation loss) of the saved best captioner, (-1, inf) when none is saved yet."""
    path = out / BEST / "selected.json"
    if not path.is_file():
        return -1, float("inf")
    data = json.loads(path.read_text())
    return int(data["step"]), float(data["val_loss"])


def _save_best(model: MotionCaptioner, out: Path, step: int, val_loss: float) -> None:
    with atomic_folder(out / BEST) as tmp:  # the weights and their step appear together, or not at all
        model.save_pretrained(tmp)
        atomic_write_text(tmp / "selected.json", json.dumps({"step": step, "val_loss": val_loss}) + "\n")


def _to(batch: tuple[torch.Tensor, list[str]], device: torch.device) -> tuple[torch.Tensor, list[str]]:
    return batch[0].to(device), batch[1]


# -- command line ------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = CaptionTrainOptions()
    p.add_argument("--frames", required=True, help="rendered frames (python -m blender_addon.render DATASET --out)")
    p.add_argument("--dataset", required=True, help="the curated dataset whose clips were rendered")
    p.add_argument("--out", required=True, help="run folder: checkpoints/, metrics.jsonl, captioner/")
    p.add_argument("--preset", choices=PRESETS, default=d.preset,
                   help="tiny: small random-init parts (CPU); paper: BLIP-2 from --blip2, LM frozen")
    p.add_argument("--blip2", default="", help="local BLIP-2 folder (ViT-G + OPT-2.7B) for --preset paper")
    p.add_argument("--num-frames", type=int, default=d.num_frames, help="frames per clip the model reads")
    p.add_argument("--image-size", type=int, default=d.image_size, help="tiny preset: frames resized to this")
    p.add_argument("--width", type=int, default=d.width, help="tiny preset: width of every part")
    p.add_argument("--patch-size", type=int, default=d.patch_size, help="tiny/minilm: vision patch size")
    p.add_argument("--crop", type=float, default=d.crop,
                   help="central share of each rendered frame the model reads (default 1: all of it)")
    p.add_argument("--layers", type=int, default=d.layers, help="tiny preset: layers of every part")
    p.add_argument("--steps", type=int, default=d.steps)
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--warmup-steps", type=int, default=d.warmup_steps)
    p.add_argument("--weight-decay", type=float, default=d.weight_decay)
    p.add_argument("--grad-clip", type=float, default=d.grad_clip)
    p.add_argument("--val-every", type=int, default=d.val_every)
    p.add_argument("--ckpt-every", type=int, default=d.ckpt_every, help="steps between checkpoints")
    p.add_argument("--itc-weight", type=float, default=d.itc_weight,
                   help="weight of BLIP-2's image-text contrastive loss on the Q-Former queries (0: off)")
    p.add_argument("--augment", action="store_true", help="random zoom and shift of the training frames")
    p.add_argument("--select", choices=("last", "val_loss"), default=d.select,
                   help="OUT/captioner: the last weights or those of the lowest validation loss")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--resume-intact", action="store_true",
                   help="resume; when the latest checkpoint is corrupt, from the newest intact one")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda if available)")
    p.add_argument("--no-progress", action="store_true")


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


__all__ = ["CaptionTrainOptions", "build_model", "train_captioner", "add_arguments", "run"]
