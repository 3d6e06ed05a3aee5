"""An evaluator as a folder (``mdd train-eval``'s ``OUT/evaluator``) and what scoring loads: the bundle of the
evaluator, its word vectors and the tagger it was trained with, or Guo et al.'s official checkpoint."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from mdd_core.data.pos import get_tagger
from mdd_core.errors import CheckpointError
from mdd_core.evaluation.evaluator import MotionTextEvaluator
from mdd_core.evaluation.words import WordVectorizer
from mdd_core.io import atomic_folder, atomic_write_text, read_json

__all__ = ["EvaluatorBundle", "save_evaluator_bundle", "load_evaluator_bundle", "load_evaluation"]


@dataclasses.dataclass
class EvaluatorBundle:
    evaluator: MotionTextEvaluator
    words: WordVectorizer
    tagger: str  # a get_tagger() name
    text: dict  # text.json
    training: dict  # training.json (empty if absent)


def save_evaluator_bundle(folder: str | Path, evaluator: MotionTextEvaluator, words: WordVectorizer,
                          text: dict, training: dict) -> Path:
    """Write the evaluator, its word vectors, ``text.json`` and ``training.json`` as one atomic folder."""
    if words.dim != evaluator.config.dim_word:
        raise ValueError(f"word vectors are {words.dim}-d but the evaluator expects {evaluator.config.dim_word}")
    folder = Path(folder)
    with atomic_folder(folder) as tmp:
        evaluator.write_pretrained(tmp)
        words.save(tmp)
        atomic_write_text(tmp / "text.json", json.dumps(text, indent=2) + "\n")
        atomic_write_text(tmp / "training.json", json.dumps(training, indent=2) + "\n")
    return folder


def load_evaluator_bundle(folder: str | Path, device: str = "cpu") -> EvaluatorBundle:
    """Read a folder written by :func:`save_evaluator_bundle` (``mdd train-eval``'s ``OUT/evaluator``)."""
    folder = Path(folder)
    evaluator = MotionTextEvaluator.from_pretrained(folder, device=device)
    words = WordVectorizer.load(folder)
    text = read_json(folder / "text.json")
    if words.dim != evaluator.config.dim_word:
        raise CheckpointError(f"{folder}: vectors.npy is {words.dim}-d, config.json expects "
                              f"{evaluator.config.dim_word}")
    if not isinstance(text.get("tagger"), str):
        raise CheckpointError(f"{folder / 'text.json'}: no 'tagger' name")
    training = read_json(folder / "training.json") if (folder / "training.json").is_file() else {}
    return EvaluatorBundle(evaluator, words, text["tagger"], text, training)


def load_evaluation(*, evaluator: str | Path | None = None, official_evaluator: str | Path | None = None,
                    evaluator_meta: str | Path | None = None, glove: str | Path | None = None,
                    tagger: str | None = None, device: str = "cpu") -> tuple[Any, _LazyTagger]:
    """The ``protocol.Evaluation`` (evaluator, word vectors, the sentence stating which) and the POS tagger for
    captions: the project's bundle (``evaluator``, from ``mdd train-eval``) or Guo et al.'s official checkpoint
    (``official_evaluator`` + ``evaluator_meta`` + ``glove``)."""
    from mdd_core.evaluation.protocol import Evaluation

    if evaluator is not None:
        bundle = load_evaluator_bundle(evaluator, device=device)
        training = bundle.training
        trained_on = training.get("dataset_name") or training.get("dataset") or "an unrecorded dataset"
        text = (f"the project's Guo et al. evaluator trained by mdd train-eval on {trained_on} "
                f"({Path(evaluator).resolve()}; word vectors: {bundle.text.get('word_vectors', 'unrecorded')})")
        evaluation = Evaluation(bundle.evaluator, bundle.words, text, bundle.text.get("max_text_len", 20))
        tagger = tagger or bundle.tagger
    else:
        official = MotionTextEvaluator.from_official(official_evaluator, evaluator_meta, device=device)
        text = (f"Guo et al.'s official evaluator ({Path(official_evaluator).resolve()}) with GloVe "
                f"({Path(glove).resolve()})")
        evaluation = Evaluation(official, WordVectorizer.load(glove), text)
        tagger = tagger or "spacy"
    return evaluation, _LazyTagger(tagger, get_tagger)


class _LazyTagger:
    """Loads the tagger only if a caption lacks tokens (HumanML3D's texts carry spaCy's already)."""

    def __init__(self, name: str, factory) -> None:
        self.name, self._factory, self._tagger = name, factory, None

    def tag(self, sentence: str):
        if self._tagger is None:
            self._tagger = self._factory(self.name)
        return self._tagger.tag(sentence)
