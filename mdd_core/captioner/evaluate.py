"""``mdd caption-eval``: how good are a captioner's captions of held-out curated clips, next to human ones?

::

    mdd caption-eval --captions GENERATED.tsv --dataset CURATED --split test --evaluator EVALUATOR \\
        [--out report.json] [--references human|all] [--replications 20] [--pool 32] [--seed 0]

Clips: those of ``--split`` that the captions file (``mdd caption``'s TSV) captions and that have at
least one reference; a captioned clip missing from the dataset is an error, one of another split is
ignored (both counted in the report). References are the clip's whole-clip captions (the frames show
the whole clip, so sub-span captions are left out): by default the human-written ones (origins
``humanml3d`` and ``kitml`` in the dataset's ``captions.tsv``; a curated dataset without that file
counts every caption as human), with ``--references all`` every whole-clip caption.

Two kinds of figures, each for the generated captions and for the references themselves:

* **Text overlap.** BLEU-4: sacrebleu's corpus BLEU (lower-cased, ``13a`` tokens, default ``exp``
  smoothing) of every generated caption against all of its clip's references. ROUGE-L: rouge-score's
  F-measure (no stemming), per generated caption the best over its clip's references, averaged over
  captions. The references' own row is the ceiling, leave-one-out: on clips with >= 2 references each
  reference in turn is the hypothesis and the others its references. It has one reference fewer than
  the generated row, so the report also scores the generated captions against those same
  leave-one-out sets (like for like).
* **Through the evaluator.** R-precision top-1..3 and MM-Dist of (caption, its clip's motion) pairs
  over the evaluation protocol's pools (:func:`mdd_core.evaluation.protocol.draw_pools`: shuffled
  pools of 32, remainder dropped, the protocol's random ground-truth crop), one caption drawn per clip
  per replication; mean and 95% interval (1.96·std/√n) over replications. Both rows share the pools
  and the motion crops: the generated row takes draw_pools' caption draw (seed stream
  ``[seed, r, 0]``), the reference row draws one reference per clip from ``[seed, r, 5]``. With fewer
  clips than one pool, R-precision is not reported and MM-Dist is the mean over all clips.

The report (``--out``, JSON, written atomically) holds every figure with the counts it came from;
the command prints it as a small Markdown table.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mdd_core.data.humanml3d import Caption, HumanML3DFolder
from mdd_core.errors import DatasetError
from mdd_core.evaluation import metrics
from mdd_core.evaluation.protocol import EvalItem, Evaluation, Stat, TestSet, derive_seed, draw_pools

HUMAN_ORIGINS = ("humanml3d", "kitml")  # captions.tsv origins written by people
REFERENCE_SETS = ("human", "all")
REFERENCE_STREAM = 5  # SeedSequence stream of the reference row's caption draws (the protocol uses 0..4)
ORIGINS_HEADER = ["clip_id", "caption_no", "origin", "caption"]

Tokens = tuple[str, ...]


# -- which clips, which references ---------------------------------------------------------------------


def _same_text(a: str, b: str) -> bool:
    return " ".join(a.replace("#", " ").split()) == " ".join(b.replace("#", " ").split())


def caption_origins(folder: HumanML3DFolder) -> dict[str, list[tuple[str, str]]] | None:
    """``captions.tsv`` of a corpus -> {clip_id: [(origin, text)] in caption_no order}; None if absent."""
    path = folder.root / "captions.tsv"
    if not path.is_file():
        return None
    lines = path.read_text(encoding="utf-8").splitlines()
    if not lines or lines[0].split("\t") != ORIGINS_HEADER:
        raise DatasetError(f"{path}: expected the header '{chr(9).join(ORIGINS_HEADER)}'")
    rows: dict[str, list[tuple[int, str, str]]] = {}
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split("\t")
        if len(parts) != 4 or not parts[1].isdigit():
            raise DatasetError(f"{path}:{n}: expected clip_id, caption_no, origin and caption separated by tabs")
        rows.setdefault(parts[0], []).append((int(parts[1]), parts[2], parts[3]))
    return {c: [(o, t) for _, o, t in sorted(r)] for c, r in rows.items()}


def reference_captions(folder: HumanML3DFolder, clip_id: str, references: str = "human",
                       origins: dict[str, list[tuple[str, str]]] | None = None) -> list[Caption]:
    """The clip's whole-clip captions of the ``references`` set, each with its origin."""
    if references not in REFERENCE_SETS:
        raise ValueError(f"--references {references!r}: choose one of {', '.join(REFERENCE_SETS)}")
    captions = folder.load_captions(clip_id)
    if origins is None:  # no corpus table: a curated dataset's captions are all human-written
        origin = "curated" if folder.info.caption_kind == "curated" else "automatic"
        tagged = [dataclasses.replace(c, origin=origin) for c in captions]
        human = ("curated",)
    else:
        listed = origins.get(clip_id, [])
        same = len(listed) == len(captions) and all(_same_text(t, c.text) for (_, t), c in zip(listed, captions,
                                                                                                   strict=True))
        if not same:
            raise DatasetError(f"{folder.root / 'captions.tsv'}: clip {clip_id}'s captions do not match "
                               f"texts/{clip_id}.txt ({len(listed)} listed, {len(captions)} in the file)")
        tagged = [dataclasses.replace(c, origin=o) for (o, _), c in zip(listed, captions, strict=True)]
        human = HUMAN_ORIGINS
    return [c for c in tagged if c.whole_clip and c.text and (references == "all" or c.origin in human)]


@dataclasses.dataclass
class ClipSelection:
    """The clips scored, their generated captions and references, and what was left out (counts)."""

    clip_ids: list[str]
    generated: list[list[str]]
    references: list[list[Caption]]
    counts: dict[str, int]


def select_clips(captions: dict[str, list[str]], folder: HumanML3DFolder, split: str = "test",
                 references: str = "human", *, source: str = "captions") -> ClipSelection:
    """Clips of ``split`` with generated captions and >= 1 reference; ``source`` names the captions file."""
    if references not in REFERENCE_SETS:
        raise ValueError(f"--references {references!r}: choose one of {', '.join(REFERENCE_SETS)}")
    unknown = sorted(c for c in captions if not folder.motion_path(c).is_file())
    if unknown:
        raise DatasetError(f"{source}: {len(unknown)} captioned clips are not in the dataset {folder.root} "
                           f"(e.g. {unknown[0]})")
    split_ids = list(dict.fromkeys(folder.ids(split)))
    if not split_ids:
        raise DatasetError(f"{folder.root / (split + '.txt')}: split {split!r} is empty")
    in_split = [c for c in split_ids if c in captions]
    if not in_split:
        raise DatasetError(f"{source}: none of its {len(captions)} clips is in split {split!r} of {folder.root}")
    origins = caption_origins(folder)
    if references == "human" and origins is None and folder.info.caption_kind != "curated":
        raise DatasetError(f"{folder.root}: an automatic-caption dataset without captions.tsv has no human "
                           "captions; pass --references all or a curated dataset")
    ids, generated, refs = [], [], []
    for clip_id in in_split:
        clip_refs = reference_captions(folder, clip_id, references, origins)
        if clip_refs:
            ids.append(clip_id)
            generated.append(list(captions[clip_id]))
            refs.append(clip_refs)
    if not ids:
        raise DatasetError(f"{folder.root}: none of the {len(in_split)} captioned clips of split {split!r} has a "
                           f"{references} whole-clip caption to compare with (try --references all)")
    counts = {"split_clips": len(split_ids), "captioned_clips_in_split": len(in_split),
              "captioned_clips_outside_split": len(captions) - len(in_split),
              "clips_without_references": len(in_split) - len(ids), "clips": len(ids),
              "generated_captions": sum(len(g) for g in generated), "references": sum(len(r) for r in refs)}
    return ClipSelection(ids, generated, refs, counts)


# -- text overlap ----------------------------------------------------------------------------------------


def corpus_bleu(hypotheses: Sequence[str], references: Sequence[Sequence[str]]) -> tuple[float, str]:
    """Corpus BLEU-4 (0..100) of hypothesis i against its own references ``references[i]`` (any number),
    and sacrebleu's signature of the settings."""
    import sacrebleu

    if len(hypotheses) != len(references) or not hypotheses:
        raise ValueError(f"bleu4: need as many reference lists as hypotheses (>= 1), got {len(references)} "
                         f"for {len(hypotheses)}")
    if any(not r for r in references):
        raise ValueError("bleu4: every hypothesis needs at least one reference")
    width = max(len(r) for r in references)
    streams = [[r[k] if k < len(r) else None for r in references] for k in range(width)]  # None: no such ref
    bleu = sacrebleu.BLEU(lowercase=True, tokenize="13a")
    score = float(bleu.corpus_score(list(hypotheses), streams).score)
    return score, str(bleu.get_signature())


def bleu4(hypotheses: Sequence[str], references: Sequence[Sequence[str]]) -> float:
    """Corpus BLEU-4 (0..100), lower-cased, 13a tokens: :func:`corpus_bleu` without the signature."""
    return corpus_bleu(hypotheses, references)[0]


_ROUGE = None


def rouge_l(hypothesis: str, references: Sequence[str]) -> float:
    """ROUGE-L F-measure (rouge-score, no stemming) of ``hypothesis`` against its best reference."""
    global _ROUGE
    if not references:
        raise ValueError("rouge_l: needs at least one reference")
    if _ROUGE is None:
        from rouge_score import rouge_scorer

        _ROUGE = rouge_scorer.RougeScorer(["rougeL"], use_stemmer=False)
    return float(_ROUGE.score_multi(list(references), hypothesis)["rougeL"].fmeasure)


def text_scores(hypotheses: Sequence[Sequence[str]], references: Sequence[Sequence[str]]) -> dict[str, Any]:
    """BLEU-4 and mean ROUGE-L of each group's hypotheses against the group's references."""
    hyps = [h for group in hypotheses for h in group]
    refs = [list(r) for group, r in zip(hypotheses, references, strict=True) for _ in group]
    if not hyps:
        raise ValueError("text_scores: no hypotheses")
    rouge = [rouge_l(h, r) for h, r in zip(hyps, refs, strict=True)]
    bleu, signature = corpus_bleu(hyps, refs)
    return {"bleu4": bleu, "bleu_signature": signature, "rouge_l": float(np.mean(rouge)),
            "clips": sum(1 for g in hypotheses if g), "hypotheses": len(hyps),
            "references": sum(len(r) for g, r in zip(hypotheses, references, strict=True) if g)}


def leave_one_out(generated: Sequence[Sequence[str]], references: Sequence[Sequence[str]]
                  ) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """The references' ceiling (each against the others) and the generated captions against the same
    leave-one-out sets, on the clips with >= 2 references; (None, None) when there is no such clip."""
    ceiling_h, ceiling_r, matched_h, matched_r = [], [], [], []
    clips = used = 0
    for gen, refs in zip(generated, references, strict=True):
        if len(refs) < 2:
            continue
        clips, used = clips + 1, used + len(refs)
        for i, ref in enumerate(refs):
            others = [r for j, r in enumerate(refs) if j != i]
            ceiling_h.append([ref])
            ceiling_r.append(others)
            matched_h.append(list(gen))
            matched_r.append(others)
    if not clips:
        return None, None
    ceiling, matched = text_scores(ceiling_h, ceiling_r), text_scores(matched_h, matched_r)
    for scores in (ceiling, matched):  # counted per clip, not per held-out set
        scores["clips"], scores["references"] = clips, used
    return ceiling, matched


# -- through the evaluator -------------------------------------------------------------------------------


class CaptionedClips(TestSet):
    """A :class:`TestSet` of whole clips whose captions are the generated ones (what ``draw_pools`` draws)."""

    def __init__(self, folder: HumanML3DFolder, split: str, clip_ids: Sequence[str],
                 captions: Sequence[Sequence[tuple[str, Tokens]]], motions: Sequence[np.ndarray]) -> None:
        self.folder, self.split = folder, split
        self.fps, self.skeleton = folder.info.fps, folder.info.skeleton
        self.names = list(clip_ids)
        self.motions = list(motions)
        self.captions = [list(c) for c in captions]


def _with_reference(item: EvalItem, references: Sequence[tuple[str, Tokens]], rng: np.random.Generator) -> EvalItem:
    text, tokens = references[int(rng.integers(0, len(references)))]
    return dataclasses.replace(item, caption=text, tokens=tokens)


def retrieval_scores(clips: CaptionedClips, references: Sequence[Sequence[tuple[str, Tokens]]],
                     evaluation: Evaluation, *, replications: int = 20, pool: int = 32, seed: int = 0,
                     unit_length: int = 4) -> dict[str, Any]:
    """R-precision top-1..3 and MM-Dist of the generated and the reference rows over shared pools."""
    if replications < 1 or pool < 2 or seed < 0:
        raise ValueError(f"replications >= 1, pool >= 2 and seed >= 0 needed, got {replications}, {pool}, {seed}")
    if len(references) != len(clips) or any(not r for r in references):
        raise ValueError("references: one non-empty list per clip needed")
    n = len(clips)
    if n < 2:
        raise DatasetError(f"{clips.folder.root} [{clips.split}]: {n} clip is too few to score through the evaluator")
    pooled = n >= pool
    size = pool if pooled else n
    values: dict[str, dict[str, list[float]]] = {"generated": {}, "reference": {}}
    for r in range(replications):
        pools = draw_pools(clips, size, np.random.default_rng(derive_seed(seed, r, 0)), unit_length=unit_length,
                           max_text_len=evaluation.max_text_len)
        ref_rng = np.random.default_rng(derive_seed(seed, r, REFERENCE_STREAM))
        ref_pools = [[_with_reference(it, references[it.index], ref_rng) for it in p] for p in pools]
        motion = np.concatenate([evaluation.motions([clips.crop(it) for it in p], "ground truth") for p in pools])
        for row, row_pools in (("generated", pools), ("reference", ref_pools)):
            text = np.concatenate([evaluation.texts(p) for p in row_pools])
            scores = {"mm_dist": metrics.mm_dist(text, motion, batch_size=size)}
            if pooled:
                top = metrics.r_precision(text, motion, top_k=min(3, pool), batch_size=pool)
                scores.update({f"top{k + 1}": float(v) for k, v in enumerate(top)})
            for k, v in scores.items():
                values[row].setdefault(k, []).append(v)
    rows = {row: {k: dataclasses.asdict(Stat.of(v)) for k, v in vals.items()} for row, vals in values.items()}
    return {"evaluator": evaluation.description, "replications": replications, "pool": pool, "seed": seed,
            "clips": n, "pools_per_replication": n // pool, "pooled_clips": (n // pool) * pool,
            "r_precision": pooled, "rows": rows,
            "note": "" if pooled else (f"{n} clips do not fill one pool of {pool}: no R-precision; MM-Dist is the "
                                       "mean over all clips (pass --pool or --references all for more clips)")}


def _tokens(caption: str, tagger: Any) -> Tokens:
    from mdd_core.data.pos import caption_tokens

    if tagger is None:
        raise ValueError(f"caption {caption!r} has no word/POS tokens and no tagger was given")
    return tuple(caption_tokens(caption, tagger))


# -- the report ------------------------------------------------------------------------------------------


def evaluate_captions(captions: dict[str, list[str]], folder: HumanML3DFolder, split: str = "test",
                      evaluation: Evaluation | None = None, tagger: Any = None, *, references: str = "human",
                      replications: int = 20, pool: int = 32, seed: int = 0, unit_length: int = 4,
                      source: str = "captions") -> dict[str, Any]:
    """The whole report: counts, text overlap (generated, ceiling, like for like), evaluator rows.

    ``evaluation`` None skips the evaluator figures; ``tagger`` (a POS tagger, ``.tag``) gives the
    generated captions (and references stored without tokens) their word/POS tokens.
    """
    sel = select_clips(captions, folder, split, references, source=source)
    ref_texts = [[c.text for c in refs] for refs in sel.references]
    generated = text_scores(sel.generated, ref_texts)
    ceiling, matched = leave_one_out(sel.generated, ref_texts)
    report: dict[str, Any] = {
        "captions_file": source, "dataset": str(folder.root.resolve()), "split": split, "references": references,
        "reference_origins": list(HUMAN_ORIGINS) if references == "human" else "every origin",
        "counts": sel.counts,
        "origins_used": _origin_counts(sel.references),
        "text": {"generated": generated, "reference_leave_one_out": ceiling, "generated_leave_one_out": matched,
                 "bleu": f"sacrebleu corpus BLEU-4 ({generated['bleu_signature']})",
                 "rouge_l": "rouge-score rougeL F-measure, no stemming, best reference per hypothesis, mean"},
        "evaluator": None,
    }
    if evaluation is not None:
        keep = [i for i, c in enumerate(sel.clip_ids) if len(folder.load_motion(c)) >= 2 * unit_length]
        gen = [[(t, _tokens(t, tagger)) for t in sel.generated[i]] for i in keep]
        refs = [[(c.text, tuple(c.tokens) or _tokens(c.text, tagger)) for c in sel.references[i]] for i in keep]
        clips = CaptionedClips(folder, split, [sel.clip_ids[i] for i in keep], gen,
                               [folder.load_motion(sel.clip_ids[i]) for i in keep])
        report["counts"]["clips_too_short_for_evaluator"] = len(sel.clip_ids) - len(keep)
        report["evaluator"] = retrieval_scores(clips, refs, evaluation, replications=replications, pool=pool,
                                               seed=seed, unit_length=unit_length)
    return report


def _origin_counts(references: Sequence[Sequence[Caption]]) -> dict[str, int]:
    out: dict[str, int] = {}
    for refs in references:
        for c in refs:
            out[c.origin] = out.get(c.origin, 0) + 1
    return out


def _num(value: float | None, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def markdown_table(report: dict[str, Any]) -> str:
    """Rows: the references (leave-one-out text figures) and the generated captions; then how."""
    from mdd_core.evaluation.table import format_stat

    counts, text, ev = report["counts"], report["text"], report["evaluator"]
    ceiling = text["reference_leave_one_out"] or {}
    ev_rows = ev["rows"] if ev else {}
    ref_name = "Human captions" if report["references"] == "human" else "All references"
    lines = ["| Captions | BLEU-4 ↑ | ROUGE-L ↑ | R@1 ↑ | R@2 ↑ | R@3 ↑ | MM-Dist ↓ | Clips (text / evaluator) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    ev_clips = str(ev["clips"]) if ev else "-"
    for name, key, txt in ((f"{ref_name} (BLEU, ROUGE-L: leave-one-out)", "reference", ceiling),
                           ("Generated captions", "generated", text["generated"])):
        m = ev_rows.get(key, {})
        cells = [_num(txt.get("bleu4"), 2), _num(txt.get("rouge_l"), 3),
                 *(format_stat(m.get(k)) for k in ("top1", "top2", "top3", "mm_dist")),
                 f"{txt.get('clips', 0)} / {ev_clips}"]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    g = text["generated"]
    lines += ["", f"- Data: split {report['split']} of {report['dataset']}: {counts['clips']} clips scored "
              f"({counts['generated_captions']} generated captions, {counts['references']} references: "
              f"{', '.join(f'{k} {v}' for k, v in report['origins_used'].items())}); "
              f"{counts['clips_without_references']} captioned clips skipped without references, "
              f"{counts['captioned_clips_outside_split']} captioned clips outside the split ignored, "
              f"{counts['split_clips'] - counts['captioned_clips_in_split']} clips of the split not captioned",
              f"- References: {report['references']} ("
              + (", ".join(HUMAN_ORIGINS) if report["references"] == "human" else "every origin")
              + "), whole-clip captions only",
              f"- BLEU-4: {text['bleu']}; ROUGE-L: {text['rouge_l']}; generated row: {g['hypotheses']} captions"]
    if ceiling:
        mt = text["generated_leave_one_out"]
        lines.append(f"- Leave-one-out ({ceiling['clips']} clips with >= 2 references, {ceiling['hypotheses']} "
                     f"held-out references); the generated captions against the same reduced sets: BLEU-4 "
                     f"{mt['bleu4']:.2f}, ROUGE-L {mt['rouge_l']:.3f}")
    else:
        lines.append("- Leave-one-out: no clip has >= 2 references, so no ceiling")
    if ev:
        pool = ev["pool"]
        lines.append(f"- Evaluator: {ev['evaluator']}; {ev['replications']} replications (mean ±95% interval, seed "
                     f"{ev['seed']}), pools of {pool} ({ev['pools_per_replication']} per replication, remainder "
                     "dropped), shared by both rows; one caption drawn per clip and replication")
        if ev["r_precision"]:
            lines.append("- R-precision chance level: " + ", ".join(f"top-{k} {k / pool:.3f}" for k in (1, 2, 3)
                                                                    if k <= pool))
        if ev["note"]:
            lines.append(f"- Note: {ev['note']}")
    return "\n".join(lines) + "\n"


def write_report(out: str | Path, report: dict[str, Any]) -> Path:
    import json

    from mdd_core.io import atomic_write_text

    atomic_write_text(out, json.dumps(report, indent=2, ensure_ascii=False) + "\n")
    return Path(out)


# -- command line ------------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--captions", required=True, type=Path, help="generated captions TSV (mdd caption)")
    p.add_argument("--dataset", required=True, type=Path, help="the curated dataset the clips come from")
    p.add_argument("--split", default="test", help="split to score (default: %(default)s)")
    p.add_argument("--evaluator", required=True, type=Path, help="evaluator folder (mdd train-eval's OUT/evaluator)")
    p.add_argument("--references", choices=REFERENCE_SETS, default="human",
                   help="human: captions of origin humanml3d/kitml (default); all: every whole-clip caption")
    p.add_argument("--out", type=Path, default=None, help="JSON report to write (atomically)")
    p.add_argument("--replications", type=int, default=20, help="default: %(default)s")
    p.add_argument("--pool", type=int, default=32, help="R-precision pool (default: %(default)s, the protocol's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda if available)")


def run(args: argparse.Namespace) -> int:
    from mdd_core.captioner.generate import read_captions_tsv
    from mdd_core.evaluation.bundle import load_evaluation

    for value, flag, low in ((args.replications, "--replications", 1), (args.pool, "--pool", 2),
                             (args.seed, "--seed", 0)):
        if value < low:
            raise ValueError(f"{flag} must be at least {low}, got {value}")
    if not args.evaluator.is_dir():
        raise ValueError(f"--evaluator {args.evaluator}: folder not found")
    captions = read_captions_tsv(args.captions)
    folder = HumanML3DFolder(args.dataset)
    select_clips(captions, folder, args.split, args.references, source=str(args.captions))  # fail before loading
    import torch

    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    evaluation, tagger = load_evaluation(evaluator=args.evaluator, device=device)
    dim = evaluation.evaluator.config.dim_pose
    if dim != folder.skeleton.feature_dim:
        raise ValueError(f"--evaluator {args.evaluator} reads {dim}-D features, --dataset {args.dataset} has "
                         f"{folder.skeleton.feature_dim}-D ({folder.info.skeleton})")
    report = evaluate_captions(captions, folder, args.split, evaluation, tagger, references=args.references,
                               replications=args.replications, pool=args.pool, seed=args.seed,
                               unit_length=evaluation.evaluator.config.unit_length, source=str(args.captions))
    report["captions_file"] = str(args.captions.resolve())
    print(markdown_table(report), end="")
    if args.out is not None:
        print(f"caption-eval: wrote {write_report(args.out, report)}")
    return 0


__all__ = ["HUMAN_ORIGINS", "REFERENCE_SETS", "caption_origins", "reference_captions", "ClipSelection",
           "select_clips", "corpus_bleu", "bleu4", "rouge_l", "text_scores", "leave_one_out", "CaptionedClips",
           "retrieval_scores", "evaluate_captions", "markdown_table", "write_report", "add_arguments", "run"]
