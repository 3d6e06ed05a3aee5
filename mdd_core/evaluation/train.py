"""``mdd train-eval``: train Guo et al.'s evaluator on a dataset in HumanML3D layout (R§6.2 "Training").

::

    mdd train-eval --dataset DATASET --out runs/evaluator [--word-vectors GLOVE_DIR] [--resume]

Two stages, each run by the shared training loop (checkpoints, exact resume, ``metrics.jsonl``):

1. ``OUT/movement``: the movement conv encoder and decoder on every 40-frame train window; L1
   reconstruction + 0.001·mean|z| + 0.001·L1(z[1:], z[:-1]); Adam 1e-4, batch 128, no clipping.
2. ``OUT/match``: the text and motion encoders with the movement encoder frozen (eval, no grad);
   Hadsell's contrastive loss ``mean(d²)`` on matched pairs + ``mean(max(0, m − d)²)`` on negatives,
   margin 10; negatives = the batch's motions rolled by ``shift = randint(0, bs − 1)`` ∈ [0, bs − 2]
   as the reference draws it, so shift 0 (one step in bs − 1) makes the "negatives" the positives
   (kept: it is how the released evaluator was trained). Adam 1e-4, grad clip 0.5, batch 32. Each
   epoch: validation loss, R-precision top-1..3 and MM-Dist on the val split (pools = batches).
   ``OUT/match/finest`` = the lowest validation loss.

The result, ``OUT/evaluator``, holds the evaluator (``save_pretrained``), its word vectors
(``vectors.npy`` + ``vocab.json``), ``text.json`` (tagger and word-vector source, so scoring tags
new captions the same way) and ``training.json`` (options, finest epoch, test-split scores with
chance levels); ``evaluation.bundle.load_evaluator_bundle`` reads it back.

Departures (documented, small): the loop clips the global gradient norm of both encoders at 0.5
where the reference clips each encoder separately (with Adam a per-step rescaling mostly cancels);
validation batches are drawn once with a fixed seed, so epochs are compared on the same data; the
validation loss is the plain mean over batches (the reference divides by batches + 1).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mdd_core.config import ConfigBase
from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.data.pos import get_tagger
from mdd_core.errors import DatasetError
from mdd_core.evaluation.bundle import save_evaluator_bundle
from mdd_core.evaluation.data import FEAT_BIAS, MatchBatch, MatchingSet, WindowSet, evaluator_statistics, load_windows
from mdd_core.evaluation.evaluator import (
    NUM_CONTACT_DIMS,
    EvaluatorConfig,
    MotionTextEvaluator,
    MovementConvDecoder,
    MovementConvEncoder,
)
from mdd_core.evaluation.metrics import mm_dist, r_precision
from mdd_core.evaluation.words import WordVectorizer
from mdd_core.evaluation.wordvec_build import DEFAULT_BACKBONE, build_word_vectors, describe_source, vocabulary_words
from mdd_core.io import atomic_folder, atomic_write_text, read_json
from mdd_core.resources import preset_names, preset_path
from mdd_core.training import ddp
from mdd_core.training.loop import FitResult, LoopConfig, fit
from mdd_core.training.options import options_from_args
from mdd_core.training.sampler import EpochSampler

VAL_WINDOWS = 1024  # fixed validation windows of the movement stage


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


# -- losses ------------------------------------------------------------------------------------------


class MovementAutoencoder(nn.Module):
    """Movement pre-training: the evaluator's conv encoder (contacts dropped) and a conv decoder."""

    def __init__(self, config: EvaluatorConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.encoder = MovementConvEncoder(c.dim_pose - NUM_CONTACT_DIMS, c.dim_movement_enc_hidden,
                                           c.dim_movement_latent)
        self.decoder = MovementConvDecoder(c.dim_movement_latent, c.dim_movement_dec_hidden, c.dim_pose)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.encoder(x[..., : self.config.dim_pose - NUM_CONTACT_DIMS])
        return self.decoder(z), z


def movement_loss(recon: torch.Tensor, x: torch.Tensor, z: torch.Tensor, sparsity: float = 0.001,
                  smooth: float = 0.001) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``L1(recon, x) + sparsity·mean|z| + smooth·L1(z[:, 1:], z[:, :-1])`` (DecompTrainerV3)."""
    rec = F.l1_loss(recon, x)
    sparse = z.abs().mean()
    smoothness = F.l1_loss(z[:, 1:], z[:, :-1])
    loss = rec + sparsity * sparse + smooth * smoothness
    return loss, {"loss": loss.detach(), "rec": rec.detach(), "sparsity": sparse.detach(),
                  "smooth": smoothness.detach()}


def contrastive_loss(text_emb: torch.Tensor, motion_emb: torch.Tensor, shift: int, margin: float = 10.0
                     ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Matched pairs pulled together, motions rolled by ``shift`` pushed beyond ``margin`` (Hadsell)."""
    b = text_emb.shape[0]
    rolled = motion_emb[(torch.arange(b, device=motion_emb.device) + shift) % b]
    pos = F.pairwise_distance(text_emb, motion_emb).pow(2).mean()
    neg = torch.clamp(margin - F.pairwise_distance(text_emb, rolled), min=0.0).pow(2).mean()
    loss = pos + neg
    return loss, {"loss": loss.detach(), "loss_pos": pos.detach(), "loss_neg": neg.detach()}


class MatchingModel(nn.Module):
    """The evaluator during matching: its movement encoder stays frozen and in eval mode."""

    def __init__(self, evaluator: MotionTextEvaluator) -> None:
        super().__init__()
        self.evaluator = evaluator
        self.config = evaluator.config
        evaluator.movement_encoder.requires_grad_(False)

    def train(self, mode: bool = True) -> MatchingModel:
        super().train(mode)
        self.evaluator.movement_encoder.eval()  # no dropout: the reference's train_mode()
        return self

    def forward(self, batch: MatchBatch) -> tuple[torch.Tensor, torch.Tensor]:
        ev = self.evaluator
        text = ev.encode_text(batch.word_embs, batch.pos_onehot, batch.cap_lens)
        return text, ev.encode_motion(batch.motions, batch.m_lens)


# -- scores ------------------------------------------------------------------------------------------


def chance_levels(pool: int, top_k: int = 3) -> list[float]:
    return [min(k, pool) / pool for k in range(1, top_k + 1)]


@torch.no_grad()
def matching_scores(evaluator: MotionTextEvaluator, batches: list[MatchBatch]) -> dict[str, float]:
    """R-precision top-1..3 and MM-Dist with each batch as one pool, plus the chance levels."""
    if not batches:
        raise ValueError("matching_scores: no batches")
    text, motion = [], []
    for b in batches:
        text.append(evaluator.embed_text(b.word_embs, b.pos_onehot, b.cap_lens).cpu().numpy())
        motion.append(evaluator.embed_motion(b.motions, b.m_lens).cpu().numpy())
    pool = len(batches[0])
    t, m = np.concatenate(text), np.concatenate(motion)
    top = r_precision(t, m, top_k=min(3, pool), batch_size=pool)
    out = {f"top{k + 1}": float(v) for k, v in enumerate(top)}
    out.update({f"chance_top{k + 1}": c for k, c in enumerate(chance_levels(pool, len(top)))})
    out.update({"mm_dist": mm_dist(t, m, batch_size=pool), "pool": pool, "samples": len(t)})
    return out


# -- training ----------------------------------------------------------------------------------------


def _loop_config(opts: TrainEvalOptions, total: int, per_epoch: int, progress: bool, clip: float) -> LoopConfig:
    return LoopConfig(total_steps=total, lr=opts.lr, betas=(0.9, 0.999), weight_decay=0.0, schedule="constant",
                      warmup_steps=0, grad_clip=clip, log_every=min(50, per_epoch), val_every=per_epoch,
                      ckpt_every=min(per_epoch, 1000), seed=opts.seed, progress=progress)


def _steps(epochs: float, per_epoch: int) -> int:
    return max(1, math.ceil(epochs * per_epoch - 1e-9))


def _evaluator_config(opts: TrainEvalOptions, folder: HumanML3DFolder, dim_word: int) -> EvaluatorConfig:
    skeleton, dim_pose = folder.info.skeleton, folder.skeleton.feature_dim
    if opts.evaluator_config:
        config = EvaluatorConfig.load(opts.evaluator_config)
        if config.dim_word != dim_word:
            raise ValueError(f"evaluator config {opts.evaluator_config}: dim_word {config.dim_word} but the word "
                             f"vectors are {dim_word}-d")
    else:
        config = EvaluatorConfig.kit() if skeleton == "kit" else EvaluatorConfig.t2m()
    return dataclasses.replace(config, skeleton=skeleton, dim_pose=dim_pose, dim_word=dim_word)


def _word_vectors(opts: TrainEvalOptions, out: Path, sets: list[MatchingSet]) -> tuple[WordVectorizer, str]:
    if (out / "words" / "vectors.npy").is_file():  # a resumed run keeps the vectors it started with
        words = WordVectorizer.load(out / "words")
    elif opts.word_vectors:
        words = WordVectorizer.load(opts.word_vectors)
        words.save(out / "words")
    else:
        words = build_word_vectors(vocabulary_words(t for s in sets for t in s.all_tokens()), opts.backbone)
        words.save(out / "words")
    source = str(Path(opts.word_vectors).resolve()) if opts.word_vectors else describe_source(opts.backbone)
    return words, source


def word_coverage(words: WordVectorizer, data: MatchingSet) -> float:
    """Share of caption tokens whose word has a vector (the others read as 'unk')."""
    tokens = [t.rpartition("/")[0] for caption in data.all_tokens() for t in caption]
    return sum(w in words for w in tokens) / max(len(tokens), 1)


def _check_out(opts: TrainEvalOptions, out: Path, resume: bool) -> None:
    saved = out / "options.json"
    if resume and saved.is_file():
        old = TrainEvalOptions.load(saved).to_dict()
        new = opts.to_dict()
        changed = sorted(k for k in new if k != "epochs_match" and old.get(k) != new[k])
        if changed:
            raise ValueError(f"--resume: {out} was trained with other options ({', '.join(changed)}); "
                             "only --epochs-match may change")
    elif out.exists() and any(out.iterdir()):
        hint = "it is not a train-eval run" if resume else "pass --resume to continue that run"
        raise ValueError(f"--out {out}: not empty; {hint}, or choose another folder")
    out.mkdir(parents=True, exist_ok=True)
    opts.save(saved)


def train_evaluator(opts: TrainEvalOptions, out: str | Path, *, resume: bool = False, device: str | None = None,
                    progress: bool = True, resume_intact: bool = False) -> dict:
    """Both stages and the export to ``OUT/evaluator``; returns the summary written to training.json."""
    with ddp.session(device) as info:
        if info.world_size > 1:
            raise ValueError("train-eval runs in one process (the batch's negatives are not sharded)")
        return _train(opts, Path(out), resume, info, progress, resume_intact)


def _train(opts: TrainEvalOptions, out: Path, resume: bool, info: ddp.DistInfo, progress: bool,
           resume_intact: bool = False) -> dict:
    folder = HumanML3DFolder(opts.dataset)
    _check_out(opts, out, resume)
    tagger = get_tagger(opts.tagger)
    mean, std = evaluator_statistics(folder, opts.feat_bias, opts.feat_bias_applications)
    splits = {s: MatchingSet(folder, s, mean, std, tagger=tagger) for s in ("train", "val", "test")
              if folder.has_split(s)}
    if len(splits.get("train", ())) < opts.batch_size:
        raise DatasetError(f"{folder.root}: the train split has {len(splits.get('train', ()))} items of 40..199 "
                           f"frames, fewer than one batch of {opts.batch_size}")
    words, source = _word_vectors(opts, out, list(splits.values()))
    torch.manual_seed(opts.seed)
    config = _evaluator_config(opts, folder, words.dim)

    auto = MovementAutoencoder(config)
    movement = _train_movement(opts, folder, mean, std, auto, out / "movement", info, progress, resume_intact)
    if movement.interrupted:
        return {"interrupted": True, "stage": "movement", "step": movement.step}

    evaluator = MotionTextEvaluator(config)
    evaluator.set_normalisation(mean, std)
    evaluator.movement_encoder.load_state_dict(auto.encoder.state_dict())
    match = _train_matching(opts, splits, words, evaluator, out / "match", info, progress, resume_intact)
    if match.get("interrupted"):
        return match

    finest = MotionTextEvaluator.from_pretrained(out / "match" / "finest")
    test = {}
    if len(splits.get("test", ())) >= 2:
        test = matching_scores(finest, splits["test"].fixed_batches(words, opts.batch_size, opts.seed + 1))
    summary = {"dataset": str(folder.root.resolve()), "dataset_name": folder.info.name, "options": opts.to_dict(),
               "movement_steps": movement.step, **match, "test": test,
               "word_coverage_train": word_coverage(words, splits["train"]),
               "normalisation": f"dataset Mean/Std, root and contacts' Std / {opts.feat_bias}**"
                                f"{opts.feat_bias_applications}"}
    text = {"tagger": opts.tagger, "tagger_name": tagger.name, "word_vectors": source,
            "max_text_len": splits["train"].max_text_len}
    save_evaluator_bundle(out / "evaluator", finest, words, text, summary)
    return summary


def _train_movement(opts: TrainEvalOptions, folder: HumanML3DFolder, mean: np.ndarray, std: np.ndarray,
                    auto: MovementAutoencoder, out: Path, info: ddp.DistInfo, progress: bool,
                    resume_intact: bool = False) -> FitResult:
    windows = load_windows(folder, "train", mean, std, opts.window)
    if len(windows) == 0:
        raise DatasetError(f"{folder.root}: no train clip has {opts.window} frames")
    val = load_windows(folder, "val", mean, std, opts.window) if folder.has_split("val") else WindowSet([], 1)
    bs = opts.batch_size_movement
    per_epoch = max(1, len(windows) // bs)
    sampler = EpochSampler(len(windows), bs, opts.seed)
    val_idx = val.spread(VAL_WINDOWS) if len(val) else np.zeros(0, dtype=np.int64)

    def loss_fn(model: nn.Module, x: torch.Tensor):
        recon, z = model(x)
        return movement_loss(recon, x, z, opts.lambda_sparsity, opts.lambda_smooth)

    def validate(model: nn.Module, step: int) -> dict[str, float]:
        totals: dict[str, float] = {}
        for k in range(0, len(val_idx), bs):
            x = val.batch(val_idx[k : k + bs]).to(info.device)
            _, parts = loss_fn(model, x)
            for name, v in parts.items():
                totals[name] = totals.get(name, 0.0) + float(v) * len(x)
        return {f"val_{k}": v / len(val_idx) for k, v in totals.items()}

    config = _loop_config(opts, _steps(opts.epochs_movement, per_epoch), per_epoch, progress, clip=0.0)
    if not len(val_idx):
        config.val_every = 0
    return fit(auto, loss_fn, lambda step: windows.batch(sampler.indices(step)).to(info.device), config, out,
               info=info, validate=validate, resume=True, resume_intact=resume_intact)


def _train_matching(opts: TrainEvalOptions, splits: dict[str, MatchingSet], words: WordVectorizer,
                    evaluator: MotionTextEvaluator, out: Path, info: ddp.DistInfo, progress: bool,
                    resume_intact: bool = False) -> dict:
    train, bs = splits["train"], opts.batch_size
    per_epoch = max(1, len(train) // bs)
    sampler = EpochSampler(len(train), bs, opts.seed)
    val_batches = splits["val"].fixed_batches(words, bs, opts.seed) if len(splits.get("val", ())) >= 2 else []
    val_shifts = np.random.default_rng([opts.seed, 3]).integers(0, len(val_batches[0]) - 1, len(val_batches)) \
        if val_batches else []
    model = MatchingModel(evaluator)
    finest = out / "finest"
    best_path = finest / "finest.json"
    # The reference keeps the lowest validation loss; on a small corpus the hinge loss can rise while
    # retrieval improves, so R-precision is offered as the criterion too (lower is better for both keys).
    def criterion(metrics: dict) -> float:
        return metrics["val_loss"] if opts.select == "val_loss" else -metrics.get("val_top3", 0.0)

    best = criterion(read_json(best_path)) if best_path.is_file() else math.inf

    def get_batch(step: int) -> tuple[MatchBatch, int]:
        rng = sampler.rng(step)
        batch = train.batch(sampler.indices(step), words, rng)
        return batch.to(info.device), int(rng.integers(0, bs - 1))

    def loss_fn(m: nn.Module, data: tuple[MatchBatch, int]):
        text_emb, motion_emb = m(data[0])
        return contrastive_loss(text_emb, motion_emb, data[1], opts.margin)

    def save_finest(step: int, metrics: dict) -> None:
        with atomic_folder(finest) as tmp:
            model.evaluator.write_pretrained(tmp)
            atomic_write_text(tmp / "finest.json", json.dumps({"step": step, "epoch": step / per_epoch,
                                                               **metrics}, indent=2) + "\n")

    def validate(m: nn.Module, step: int) -> dict[str, float]:
        nonlocal best
        totals = {"loss": 0.0, "loss_pos": 0.0, "loss_neg": 0.0}
        for batch, shift in zip(val_batches, val_shifts, strict=True):
            _, parts = loss_fn(m, (batch.to(info.device), int(shift)))
            for k in totals:
                totals[k] += float(parts[k]) / len(val_batches)
        scores = matching_scores(m.evaluator, [b.to(info.device) for b in val_batches])
        metrics = {f"val_{k}": v for k, v in totals.items()}
        metrics.update({f"val_{k}": scores[k] for k in ("top1", "top2", "top3", "mm_dist") if k in scores})
        if criterion(metrics) < best:
            best = criterion(metrics)
            save_finest(step, metrics)
        return metrics

    config = _loop_config(opts, _steps(opts.epochs_match, per_epoch), per_epoch, progress, clip=opts.grad_clip)
    if not val_batches:
        config.val_every = 0
    result = fit(model, loss_fn, get_batch, config, out, info=info, validate=validate if val_batches else None,
                 resume=True, resume_intact=resume_intact)
    if result.interrupted:  # SIGTERM/SIGINT: the loop saved a checkpoint; --resume continues
        return {"interrupted": True, "stage": "match", "step": result.step}
    if not val_batches:  # no validation split: the last weights are the result
        save_finest(result.step, {})
    chance = chance_levels(len(val_batches[0])) if val_batches else []
    return {"match_steps": config.total_steps, "steps_per_epoch": per_epoch,
            "finest": read_json(best_path), "val_chance": chance}


# -- command line ------------------------------------------------------------------------------------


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


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    summary = train_evaluator(TrainEvalOptions.from_args(args), out, resume=args.resume or args.resume_intact,
                              resume_intact=args.resume_intact, device=args.device,
                              progress=not args.no_progress)
    if summary.get("interrupted"):
        print(f"train-eval: stopped in the {summary['stage']} stage at step {summary['step']}; "
              f"continue with --resume")
        return 130
    finest = summary["finest"]
    line = f"train-eval: evaluator in {out / 'evaluator'} (finest at epoch {finest.get('epoch', 0):.3g}"
    test = summary["test"]
    if test:
        line += (f"; test R-precision top-1/2/3 {test['top1']:.3f}/{test['top2']:.3f}/{test['top3']:.3f} vs chance "
                 f"{test['chance_top1']:.3f}/{test['chance_top2']:.3f}/{test['chance_top3']:.3f}, "
                 f"MM-Dist {test['mm_dist']:.3f}, pools of {test['pool']}")
    print(line + ")")
    return 0


__all__ = ["TrainEvalOptions", "MovementAutoencoder", "MatchingModel", "movement_loss", "contrastive_loss",
           "matching_scores", "chance_levels", "train_evaluator", "add_arguments", "run"]
