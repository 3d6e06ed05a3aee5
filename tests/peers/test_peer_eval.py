"""``mdd eval --peer``: peer rows scored end to end by the tiny evaluator, with and without an MDD row."""

from __future__ import annotations

import json

import torch
from test_eval_cmd import QUICK
from test_peers import tiny_pipeline
from test_train_eval import TINY as TINY_EVALUATOR
from test_train_eval import write_assets, write_dataset

from mdd_core import cli
from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.evaluation.bundle import save_evaluator_bundle
from mdd_core.evaluation.data import evaluator_statistics
from mdd_core.evaluation.evaluator import MotionTextEvaluator
from mdd_core.evaluation.words import WordVectorizer
from mdd_core.text.hsa import HSAConfig, HSATextEncoder


def test_eval_scores_peer_rows_without_an_mdd_row(tmp_path, capsys):
    dataset = write_dataset(tmp_path / "ds")
    words = WordVectorizer.load(write_assets(tmp_path, dataset) / "words")
    torch.manual_seed(0)
    evaluator = MotionTextEvaluator(TINY_EVALUATOR)
    evaluator.set_normalisation(*evaluator_statistics(HumanML3DFolder(dataset)))
    save_evaluator_bundle(tmp_path / "evaluator", evaluator.eval(), words,
                          {"tagger": "lexicon", "word_vectors": "random 16-d test vectors", "max_text_len": 20},
                          {"dataset_name": "synthetic"})
    encoder = HSATextEncoder(HSAConfig(output_dim=32))
    tiny_pipeline("ar", encoder).save_pretrained(tmp_path / "ar")
    masked = tiny_pipeline("masked", encoder)
    masked.sampling["steps"] = 2
    masked.save_pretrained(tmp_path / "masked")
    out = tmp_path / "out"
    rc = cli.main(["eval", "--rows", "real", "--peer", str(tmp_path / "ar"), "--peer", str(tmp_path / "masked"),
                   "--dataset", str(dataset), "--evaluator", str(tmp_path / "evaluator"), *QUICK, "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    names = [r["name"] for r in json.loads((out / "results.json").read_text())["rows"]]
    assert names == ["Real motion", "AR peer (T2M-GPT-style) [ar]", "Masked peer (MoMask-style, 2 iterations, s = 3) "
                     "[masked]"]
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert all("mmodality" in r["metrics"] for r in rows[1:])  # stochastic rows
    assert cli.main(["eval", "--rows", "real", "--peer-scale", "2", "--dataset", str(dataset), "--evaluator",
                     str(tmp_path / "evaluator"), *QUICK]) == 2
    assert "--peer-scale and --peer-iterations apply to peer rows" in capsys.readouterr().err
