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

The parts: ``train_options.py`` (options, flags), ``train_losses.py`` (the two objectives),
``train_stages.py`` (the two runs of the shared loop), ``train_scores.py`` (R-precision, MM-Dist).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import torch

from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.data.pos import get_tagger
from mdd_core.errors import DatasetError
from mdd_core.evaluation.bundle import save_evaluator_bundle
from mdd_core.evaluation.data import MatchingSet, evaluator_statistics
from mdd_core.evaluation.evaluator import EvaluatorConfig, MotionTextEvaluator
from mdd_core.evaluation.train_losses import MatchingModel, MovementAutoencoder, contrastive_loss, movement_loss
from mdd_core.evaluation.train_options import TrainEvalOptions, add_arguments, check_out
from mdd_core.evaluation.train_scores import chance_levels, matching_scores, word_coverage
from mdd_core.evaluation.train_stages import train_matching, train_movement
from mdd_core.evaluation.words import WordVectorizer
from mdd_core.evaluation.wordvec_build import build_word_vectors, describe_source, vocabulary_words
from mdd_core.training import ddp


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
    check_out(opts, out, resume)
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
    movement = train_movement(opts, folder, mean, std, auto, out / "movement", info, progress, resume_intact)
    if movement.interrupted:
        return {"interrupted": True, "stage": "movement", "step": movement.step}

    evaluator = MotionTextEvaluator(config)
    evaluator.set_normalisation(mean, std)
    evaluator.movement_encoder.load_state_dict(auto.encoder.state_dict())
    match = train_matching(opts, splits, words, evaluator, out / "match", info, progress, resume_intact)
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
           "matching_scores", "chance_levels", "word_coverage", "train_evaluator", "add_arguments", "run"]
