"""``mdd caption-train``'s options: the dataclass a run is decided by (``OUT/options.json``) and its flags."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from mdd_core.config import ConfigBase
from mdd_core.training.options import check_run_folder, options_from_args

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


def check_out(opts: CaptionTrainOptions, out: Path, resume: bool) -> None:
    """Write ``OUT/options.json``; a resume must match the saved options (but ``steps`` and ``ckpt_every``)."""
    check_run_folder(opts, out, resume, may_change=("steps", "ckpt_every"), command="caption-train")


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
