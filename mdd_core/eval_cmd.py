"""``mdd eval``: the standard protocol on a dataset's test split, printed as the paper's Table 2.

::

    mdd eval --model MODEL --dataset DATASET --evaluator EVALUATOR [--rows real,vq,mdd,retrieval]
             [--scales 0,1,2] [--steps 100,20] [--replications 20] [--mm-texts all|100|none] [--out DIR]
    mdd eval --vq VQ_FOLDER --dataset DATASET --official-evaluator T2M_CHECKPOINTS --glove GLOVE --rows real,vq
    mdd eval --rows real --peer runs/ar/pipeline --peer runs/masked/pipeline [--peer-scale 3] [--peer-iterations 10] ...

Rows: ``real`` (real motion), ``vq`` (the VQ-VAE's reconstruction: ``--vq`` or the first model's),
``mdd`` (one row per model x scale x steps, ground-truth lengths), ``retrieval`` (the training motion
whose caption is nearest under the first model's HSA encoder); each ``--peer`` (a ``mdd train-peer``
pipeline) adds one row after them, at the ground-truth lengths as MDD. The evaluator is a folder written by
``mdd train-eval`` (``--evaluator``) or Guo et al.'s released checkpoint with its GloVe folder
(``--official-evaluator``, ``--glove``). Prints the Markdown table and writes ``OUT/table.md`` and
``OUT/results.json`` (each atomically). Every argument is checked before anything loads.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from mdd_core.evaluation.protocol import ProtocolOptions

ROWS = ("real", "vq", "mdd", "retrieval")


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = ProtocolOptions()
    p.add_argument("--model", type=Path, action="append", default=[],
                   help="pipeline folder (repeat for ablations: one set of MDD rows per model)")
    p.add_argument("--peer", type=Path, action="append", default=[],
                   help="peer pipeline folder written by mdd train-peer (repeatable): one row each, GT lengths")
    p.add_argument("--peer-scale", type=float, default=None,
                   help="guidance scale of the masked peers (default: the folder's; AR peers keep theirs, 0)")
    p.add_argument("--peer-iterations", type=int, default=None,
                   help="decoding iterations of the masked peers (default: the folder's, 10)")
    p.add_argument("--vq", type=Path, default=None, help="VQ-VAE folder for the vq row (default: the first model's)")
    p.add_argument("--dataset", type=Path, required=True, help="dataset folder in HumanML3D layout")
    p.add_argument("--split", default="test", help="split to score (default: %(default)s)")
    p.add_argument("--evaluator", type=Path, default=None, help="evaluator folder written by mdd train-eval")
    p.add_argument("--official-evaluator", type=Path, default=None,
                   help="Guo et al.'s checkpoints: finest.tar or a folder holding (text_mot_match/)model/finest.tar")
    p.add_argument("--evaluator-meta", type=Path, default=None,
                   help="folder with the official evaluator's mean.npy/std.npy (default: meta/ beside model/)")
    p.add_argument("--glove", type=Path, default=None, help="Guo's GloVe folder (our_vab_*) for --official-evaluator")
    p.add_argument("--tagger", default=None, help="POS tagger for captions without tokens (default: the evaluator "
                   "bundle's; spacy for the official evaluator)")
    p.add_argument("--rows", default=None, help=f"comma list of {', '.join(ROWS)} (default: real,vq,mdd with "
                   "--model, else real,vq)")
    p.add_argument("--scales", default=None, help="guidance scales of the MDD rows, e.g. 0,1,2 (default: the model's)")
    p.add_argument("--steps", default=None, help="sampling steps of the MDD rows, e.g. 100,20 (default: the model's)")
    p.add_argument("--replications", type=int, default=d.replications, help="default: %(default)s")
    p.add_argument("--pool", type=int, default=d.pool, help="R-precision pool = batch size (default: %(default)s)")
    p.add_argument("--diversity-times", type=int, default=None,
                   help="Diversity pairs (default: 300 if more than 300 pooled items, else 100)")
    p.add_argument("--mm-texts", default="all", help="MModality texts: all (T2M-GPT), a number (Guo: 100) or none")
    p.add_argument("--mm-repeats", type=int, default=d.mm_repeats, help="generations per MModality text")
    p.add_argument("--mm-times", type=int, default=d.mm_times, help="MModality pairs per text")
    p.add_argument("--seed", type=int, default=d.seed, help="default: %(default)s")
    p.add_argument("--no-physics", action="store_true", help="skip the physical-plausibility metrics")
    p.add_argument("--max-rows", type=int, default=1024, help="rows per pipeline call (samples x prompts)")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda if available)")
    p.add_argument("--out", type=Path, default=Path("outputs/eval"), help="folder for table.md and results.json")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def _numbers(text: str | None, kind: type, flag: str, low: float) -> list | None:
    if text is None:
        return None
    try:
        values = [kind(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    if not values or any(v < low for v in values):
        what = "whole numbers >= 1" if kind is int else "numbers >= 0"
        raise ValueError(f"{flag} {text!r}: expected comma-separated {what}")
    return list(dict.fromkeys(values))


def _mm_texts(text: str) -> int | None:
    if text == "all":
        return None
    if text == "none":
        return 0
    if not text.isdigit():
        raise ValueError(f"--mm-texts {text!r}: expected all, none or a number of texts (Guo: 100)")
    return int(text)


def check_arguments(args: argparse.Namespace) -> tuple[list[str], ProtocolOptions]:
    """Everything checkable without loading a model: rows, sources, evaluator, numbers (flags named)."""
    rows = [r.strip() for r in (args.rows or ("real,vq,mdd" if args.model else "real,vq")).split(",") if r.strip()]
    unknown = [r for r in rows if r not in ROWS]
    if not rows or unknown:
        raise ValueError(f"--rows {args.rows!r}: choose from {', '.join(ROWS)} (comma-separated)")
    rows = list(dict.fromkeys(rows))
    needs_model = [r for r in rows if r in ("mdd", "retrieval")]
    if needs_model and not args.model:
        raise ValueError(f"--rows {','.join(needs_model)} needs --model (a pipeline folder)")
    if "vq" in rows and not args.model and args.vq is None and not args.peer:
        raise ValueError("--rows vq needs --vq (a VQ-VAE folder), --model or --peer")
    if (args.evaluator is None) == (args.official_evaluator is None):
        raise ValueError("give exactly one of --evaluator (a mdd train-eval folder) and --official-evaluator")
    if args.official_evaluator is not None and args.glove is None:
        raise ValueError("--official-evaluator needs --glove (Guo's GloVe folder with our_vab_data.npy)")
    if args.evaluator is not None and (args.glove is not None or args.evaluator_meta is not None):
        raise ValueError("--glove and --evaluator-meta go with --official-evaluator, not --evaluator")
    for path, flag in [(p, "--model") for p in args.model] + [(args.vq, "--vq"), (args.dataset, "--dataset"),
                                                               (args.evaluator, "--evaluator"),
                                                               (args.glove, "--glove")]:
        if path is not None and not path.is_dir():
            raise ValueError(f"{flag} {path}: folder not found")
    check_peers(args)
    if args.official_evaluator is not None and not args.official_evaluator.exists():
        raise ValueError(f"--official-evaluator {args.official_evaluator}: not found")
    if "mdd" not in rows and (args.scales or args.steps):
        raise ValueError("--scales and --steps apply to the mdd rows; add mdd to --rows")
    args.scale_list = _numbers(args.scales, float, "--scales", 0.0)
    args.steps_list = _numbers(args.steps, int, "--steps", 1)
    for value, flag, low in ((args.replications, "--replications", 1), (args.pool, "--pool", 2),
                             (args.mm_repeats, "--mm-repeats", 2), (args.mm_times, "--mm-times", 1),
                             (args.max_rows, "--max-rows", 1), (args.seed, "--seed", 0)):
        if value < low:
            raise ValueError(f"{flag} must be at least {low}, got {value}")
    if args.diversity_times is not None and args.diversity_times < 1:
        raise ValueError(f"--diversity-times must be at least 1, got {args.diversity_times}")
    if args.mm_times >= args.mm_repeats:
        raise ValueError(f"--mm-times {args.mm_times} must be below --mm-repeats {args.mm_repeats}")
    options = ProtocolOptions(replications=args.replications, pool=args.pool, diversity_times=args.diversity_times,
                              mm_texts=_mm_texts(args.mm_texts), mm_repeats=args.mm_repeats, mm_times=args.mm_times,
                              seed=args.seed, physics=not args.no_physics)
    return rows, options


def check_peers(args: argparse.Namespace) -> None:
    """``--peer`` folders must be peer pipelines (their model_index.json is read, nothing loads); the peer
    flags need one."""
    from mdd_core.peers.pipeline import peer_sampling

    for path in args.peer:
        if not path.is_dir():
            raise ValueError(f"--peer {path}: folder not found")
        peer_sampling(path)
    if not args.peer and (args.peer_scale is not None or args.peer_iterations is not None):
        raise ValueError("--peer-scale and --peer-iterations apply to peer rows; add --peer")
    if args.peer_scale is not None and not args.peer_scale >= 0:
        raise ValueError(f"--peer-scale must be >= 0, got {args.peer_scale}")
    if args.peer_iterations is not None and not 1 <= args.peer_iterations <= 100:
        raise ValueError(f"--peer-iterations must be 1..100, got {args.peer_iterations}")


def peer_sources(args: argparse.Namespace, peers: list, max_rows: int) -> list:
    """One row per ``--peer`` pipeline at the ground-truth lengths (the regime MDD is evaluated in)."""
    from mdd_core.evaluation.protocol import pipeline_source

    sources = []
    for path, pipe in peers:
        tag = f" [{Path(path).name}]" if len(peers) > 1 else ""
        if pipe.kind == "ar":
            scale, steps = float(pipe.sampling["scale"]), None
            guided = f", s = {scale:g}" if scale > 0 else ""
            name = f"AR peer (T2M-GPT-style{guided}){tag}"
            what = f"AR peer, next-token sampling, exactly frames / 4 tokens (END masked), guidance {scale:g}"
        else:
            scale = float(pipe.sampling["scale"] if args.peer_scale is None else args.peer_scale)
            steps = int(pipe.sampling["steps"] if args.peer_iterations is None else args.peer_iterations)
            name = f"Masked peer (MoMask-style, {steps} iterations, s = {scale:g}){tag}"
            what = f"masked peer, {steps} decoding iterations, guidance scale {scale:g}, GT lengths"
        sources.append(pipeline_source(pipe, scale, steps, name=name, max_rows=max_rows, description=what))
    return sources


def build_sources(args: argparse.Namespace, rows: list[str], test, folder, device: str) -> list:
    from mdd_core.evaluation.protocol import pipeline_source, real_source, vq_source
    from mdd_core.pipeline import MDDPipeline
    from mdd_core.validation import check_steps
    from mdd_core.vq.model import VQVAE

    if "mdd" in rows:
        paths = args.model
    elif "retrieval" in rows or ("vq" in rows and args.vq is None):
        paths = args.model[:1]  # its HSA encoder or its VQ-VAE
    else:
        paths = []
    pipes = []
    for path in paths:
        pipe = MDDPipeline.from_pretrained(path, device=device)
        pipe.set_progress_bar_config(disable=True)
        if pipe.skeleton.name != folder.info.skeleton:
            raise ValueError(f"--model {path}: makes {pipe.skeleton.name} motion, --dataset {folder.root} is "
                             f"{folder.info.skeleton}")
        pipes.append((path, pipe))
    from mdd_core.peers.pipeline import PeerPipeline

    peers = []
    for path in getattr(args, "peer", []):
        peer = PeerPipeline.from_pretrained(path, device=device)
        if peer.skeleton.name != folder.info.skeleton:
            raise ValueError(f"--peer {path}: makes {peer.skeleton.name} motion, --dataset {folder.root} is "
                             f"{folder.info.skeleton}")
        peers.append((path, peer))
    sources = []
    for row in rows:
        if row == "real":
            sources.append(real_source(test))
        elif row == "vq":
            if args.vq is not None:
                vq = VQVAE.from_pretrained(args.vq, device=device)
            else:
                vq = (pipes[0][1] if pipes else peers[0][1]).vq_vae
            sources.append(vq_source(test, vq))
        elif row == "retrieval":
            from mdd_core.evaluation.baselines import retrieval_source

            sources.append(retrieval_source(pipes[0][1].text_encoder, folder))
        else:
            for path, pipe in pipes:
                tag = f"MDD [{Path(path).name}]" if len(pipes) > 1 else "MDD"
                for steps in args.steps_list or [pipe.sampling["steps"]]:
                    check_steps(steps, pipe.schedule.num_timesteps, name=f"--steps ({path})")
                    for scale in args.scale_list or [pipe.sampling["scale"]]:
                        sources.append(pipeline_source(pipe, float(scale), int(steps), max_rows=args.max_rows,
                                                       name=f"{tag} (s = {scale:g}, {steps} steps)"))
    return sources + peer_sources(args, peers, args.max_rows)


def run(args: argparse.Namespace) -> int:
    rows, options = check_arguments(args)
    import torch

    from mdd_core.data.humanml3d import HumanML3DFolder
    from mdd_core.evaluation.bundle import load_evaluation
    from mdd_core.evaluation.protocol import TestSet, run_protocol
    from mdd_core.evaluation.table import markdown_table, write_results

    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    folder = HumanML3DFolder(args.dataset)
    evaluation, tagger = load_evaluation(evaluator=args.evaluator, official_evaluator=args.official_evaluator,
                                         evaluator_meta=args.evaluator_meta, glove=args.glove, tagger=args.tagger,
                                         device=device)
    dim = evaluation.evaluator.config.dim_pose
    if dim != folder.skeleton.feature_dim:
        raise ValueError(f"the evaluator reads {dim}-D features, --dataset {args.dataset} has "
                         f"{folder.skeleton.feature_dim}-D ({folder.info.skeleton})")
    options = dataclasses.replace(options, unit_length=evaluation.evaluator.config.unit_length)
    test = TestSet(folder, args.split, tagger=tagger, unit_length=options.unit_length)
    sources = build_sources(args, rows, test, folder, device)
    say = None if args.quiet else (lambda line: print(f"mdd eval: {line}", file=sys.stderr, flush=True))
    result = run_protocol(test, sources, evaluation, options, progress=say)
    table, data = write_results(args.out, result)
    print(markdown_table(result), end="")
    print(f"mdd eval: wrote {table} and {data} ({result.seconds:.0f} s)")
    return 0


__all__ = ["ROWS", "add_arguments", "check_arguments", "check_peers", "build_sources", "peer_sources", "run"]
