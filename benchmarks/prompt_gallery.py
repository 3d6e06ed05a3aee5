"""Everyday prompts, the same for every model: a filmstrip per prompt and the share of samples the evaluator
puts with their own prompt.

    .venv/bin/python benchmarks/prompt_gallery.py --models assets/default_model [MORE ...] \\
        --evaluator outputs/runs/evaluator_all/evaluator [--pictures assets/previews/prompts] [--samples 2]

``PROMPTS`` is fixed (README, "Everyday prompts"), so that the next model is compared by eye on the same
list: gaits, household and sports actions, and the actions HDM05 and ACCAD brought (crawl, pick up,
squat, kick, throw, lie down, sneak, hop, skip). Every model gets the same seed, length and its own
sampling defaults (``model_index.json``); a folder may be an MDD pipeline or a peer (``PeerPipeline``).

Retrieval share: each sample's motion embedding (the evaluator given by ``--evaluator``) is ranked against
the text embeddings of all prompts of the list; top-1 / top-3 are the shares of samples whose own prompt
ranks first / in the first three (chance 1/N and 3/N). ``--pictures`` writes one PNG per prompt with one row
per model and sample (the first model's picture goes in the README).
"""

from __future__ import annotations

import argparse
import json
import re
import time
from pathlib import Path

import numpy as np
import torch

PROMPTS = (
    "a person walks forward.",
    "a person runs forward.",
    "a person walks backwards.",
    "a person jumps up and down in place.",
    "a person turns around and walks back.",
    "a person sits down.",
    "a person squats down and stands back up.",
    "a person kicks with the right leg.",
    "a person throws a ball with the right hand.",
    "a person picks something up from the floor.",
    "a person crawls forward on hands and knees.",
    "a person lies down on the floor.",
    "a person sneaks forward.",
    "a person hops on both legs.",
    "a person skips forward.",
    "a person waves with the right hand.",
)


def load_model(folder: Path):
    """An MDD pipeline or a peer pipeline folder, by its model_index.json."""
    index = json.loads((folder / "model_index.json").read_text())
    if index.get("_class_name") == "PeerPipeline":
        from mdd_core.peers.pipeline import PeerPipeline

        pipe = PeerPipeline.from_pretrained(folder)
    else:
        from mdd_core.pipeline import MDDPipeline

        pipe = MDDPipeline.from_pretrained(folder)
    pipe.set_progress_bar_config(disable=True)
    return pipe


def retrieval_ranks(evaluation, tagger, prompts: list[str], features: list[np.ndarray], own: list[int]) -> np.ndarray:
    """The rank (0 = first) of each motion's own prompt among all prompts, by the evaluator's distance."""
    from mdd_core.data.pos import caption_tokens
    from mdd_core.evaluation.protocol import EvalItem

    items = [EvalItem(i, str(i), p, tuple(caption_tokens(p, tagger)), 0, 0) for i, p in enumerate(prompts)]
    text = evaluation.texts(items)
    motion = evaluation.motions(features, "gallery")
    dist = np.linalg.norm(motion[:, None, :] - text[None, :, :], axis=-1)
    own_d = dist[np.arange(len(own)), own]
    return (dist < own_d[:, None]).sum(axis=1)


def slug(prompt: str) -> str:
    return re.sub(r"[^a-z]+", "_", prompt.lower().removeprefix("a person ")).strip("_")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", type=Path, nargs="+", required=True, help="pipeline folders (MDD or peers)")
    p.add_argument("--names", nargs="*", help="a label per model (default: folder names)")
    p.add_argument("--evaluator", type=Path, required=True, help="an evaluator bundle of mdd train-eval")
    p.add_argument("--samples", type=int, default=2)
    p.add_argument("--frames", type=int, default=160)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--pictures", type=Path, help="folder for one PNG per prompt")
    p.add_argument("--json", type=Path, help="write the figures here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    from mdd_core.evaluation.bundle import load_evaluation
    from mdd_core.export.preview import save_filmstrip

    names = args.names or [m.name if m.name != "pipeline" else m.parent.name for m in args.models]
    if len(names) != len(args.models):
        raise SystemExit("--names: one per --models folder")
    evaluation, tagger = load_evaluation(evaluator=args.evaluator)
    prompts = list(PROMPTS)
    rows: dict[str, list] = {prompt: [] for prompt in prompts}
    figures = {}
    for name, folder in zip(names, args.models, strict=True):
        pipe = load_model(folder)
        t0 = time.perf_counter()
        out = pipe(prompts, frames=args.frames, samples=args.samples, seed=args.seed)
        seconds = time.perf_counter() - t0
        feats = [out.motion(i)[0] for i in range(len(out))]
        own = [i // args.samples for i in range(len(out))]
        ranks = retrieval_ranks(evaluation, tagger, prompts, feats, own)
        per_prompt = {prompts[k]: [int(r) for r in ranks[k * args.samples:(k + 1) * args.samples]]
                      for k in range(len(prompts))}
        figures[name] = {"top1": float((ranks < 1).mean()), "top3": float((ranks < 3).mean()),
                         "mean_rank": float(ranks.mean() + 1), "seconds": seconds, "ranks": per_prompt}
        print(f"{name}: top-1 {figures[name]['top1']:.3f}, top-3 {figures[name]['top3']:.3f}, mean rank "
              f"{figures[name]['mean_rank']:.2f} of {len(prompts)} ({len(out)} samples, {seconds:.1f} s)")
        for i in range(len(out)):
            prompt = prompts[own[i]]
            rank = int(ranks[i]) + 1
            rows[prompt].append((out.motion(i)[1], f"{name}, sample {i % args.samples + 1} (rank {rank})"))
    print(f"chance: top-1 {1 / len(prompts):.3f}, top-3 {3 / len(prompts):.3f}, mean rank {(len(prompts) + 1) / 2:.1f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"prompts": prompts, "frames": args.frames, "seed": args.seed,
                                         "samples": args.samples, "models": figures}, indent=1) + "\n")
    if args.pictures:
        args.pictures.mkdir(parents=True, exist_ok=True)
        for k, prompt in enumerate(prompts):
            joints, caps = zip(*rows[prompt], strict=True)
            caps = [f'"{prompt}" {c}' for c in caps]
            save_filmstrip(args.pictures / f"{k:02d}_{slug(prompt)}.png", list(joints), caps, frames=6, cell=112)


if __name__ == "__main__":
    main()
