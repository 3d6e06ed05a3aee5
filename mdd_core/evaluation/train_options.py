"""``mdd train-eval``'s options: the dataclass a run is decided by (``OUT/options.json``) and its flags."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from mdd_core.config import ConfigBase
from mdd_core.evaluation.data import FEAT_BIAS
from mdd_core.evaluation.wordvec_build import DEFAULT_BACKBONE
from mdd_core.resources import preset_names, preset_path
from mdd_core.training.options import check_run_folder, options_from_args


@dataclasses.dataclass
class TrainEvalOptions(ConfigBase):
    """Everything that decides the trained evaluator (``OUT/options.json``; a resume must match it)."""

    dataset: str = ""
    word_vectors: str = ""  # a GloVe or project vectors folder; "" = build them from ``backbone``
    backbone: str = DEFAULT_BACKBONE
    tagger: str = "lexicon"  # tags captions stored without tokens; recorded for scoring
    evaluator_config: str = ""  # an EvaluatorConfig JSON (sizes); "" = the released t2m/kit sizes
    epochs_movement: float = 270.0  # TrainDecompOptions.max_epoch (epochs over all windows)
    epochs_match: float = 300.0  # TrainTexMotMatchOptions.max_epoch
    batch_size: int = 32
    batch_size_movement: int = 128
    window: int = 40
    lr: float = 1e-4
    margin: float = 10.0
    grad_clip: float = 0.5
    lambda_sparsity: float = 0.001
    lambda_smooth: float = 0.001
    feat_bias: float = FEAT_BIAS
    feat_bias_applications: int = 1  # 1 = Std ÷ 5 as intended; 2 = ÷ 25 as the reference's code does
    seed: int = 0
    select: str = "val_loss"  # "finest": lowest val loss (the reference), or highest "val_top3" R-precision

    def __post_init__(self) -> None:
        if self.select not in ("val_loss", "val_top3"):
            raise ValueError(f"select: {self.select!r} must be 'val_loss' or 'val_top3'")
        if self.batch_size < 2:
            raise ValueError(f"batch_size: needs at least 2 (negatives come from the batch), got {self.batch_size}")
        if self.epochs_movement <= 0 or self.epochs_match <= 0:
            raise ValueError("epochs_movement and epochs_match must be positive")
        if self.window < 4 or self.window % 4:
            raise ValueError(f"window: a positive multiple of 4 frames, got {self.window}")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> TrainEvalOptions:
        """The options of parsed :func:`add_arguments` flags (paths made absolute, ``--config`` presets found)."""
        return options_from_args(cls, args, dataset=_resolved(args.dataset), word_vectors=_resolved(args.word_vectors),
                                 evaluator_config=_config_file(args.config),
                                 no_flag=("lambda_sparsity", "lambda_smooth"))


def check_out(opts: TrainEvalOptions, out: Path, resume: bool) -> None:
    """Write ``OUT/options.json``; a resume must match the saved options (but ``epochs_match``)."""
    check_run_folder(opts, out, resume, may_change=("epochs_match",), command="train-eval")


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = TrainEvalOptions()
    p.add_argument("--dataset", required=True, help="dataset folder in HumanML3D layout")
    p.add_argument("--out", required=True, help="run folder: movement/, match/, words/, evaluator/")
    p.add_argument("--word-vectors", default="", help="Guo's GloVe folder (our_vab_*) or a vectors.npy + "
                   "vocab.json folder; default: built from --backbone for the dataset's vocabulary")
    p.add_argument("--backbone", default=d.backbone, help="local model (package or folder) for built vectors")
    p.add_argument("--tagger", default=d.tagger, help="POS tagger for captions without tokens: lexicon, spacy, "
                   "spacy:<model> (recorded with the evaluator)")
    p.add_argument("--config", default="", help="a preset shipped with the package (small) or an EvaluatorConfig "
                                                "config.json (sizes); default: released sizes")
    p.add_argument("--epochs-movement", type=float, default=d.epochs_movement,
                   help="movement pre-training epochs over all train windows (fractions allowed)")
    p.add_argument("--epochs-match", type=float, default=d.epochs_match, help="text-motion matching epochs")
    p.add_argument("--batch-size", type=int, default=d.batch_size, help="matching batch = R-precision pool")
    p.add_argument("--batch-size-movement", type=int, default=d.batch_size_movement)
    p.add_argument("--window", type=int, default=d.window, help="movement pre-training window (frames)")
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--margin", type=float, default=d.margin, help="contrastive margin (negative_margin)")
    p.add_argument("--grad-clip", type=float, default=d.grad_clip)
    p.add_argument("--feat-bias", type=float, default=d.feat_bias, help="root/contact Std divisor")
    p.add_argument("--feat-bias-applications", type=int, default=d.feat_bias_applications, choices=(1, 2),
                   help="1: Std / feat_bias (intended); 2: / feat_bias**2 (the reference as coded)")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--select", choices=("val_loss", "val_top3"), default=d.select,
                   help="which validation keeps the evaluator: lowest loss (reference) or highest top-3")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--resume-intact", action="store_true",
                   help="resume; when the latest checkpoint is corrupt, from the newest intact one")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda if available)")
    p.add_argument("--no-progress", action="store_true")


def _resolved(path: str) -> str:
    return str(Path(path).resolve()) if path else ""


def _config_file(value: str) -> str:
    """``--config``: the name of a preset shipped with the package (mdd_core/evaluation/presets) or a file."""
    return str(preset_path(value)) if value in preset_names() else _resolved(value)
