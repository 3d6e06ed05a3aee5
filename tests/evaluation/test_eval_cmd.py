"""``mdd eval`` end to end: a tiny saved pipeline, a tiny evaluator bundle, a tiny synthetic dataset.

The command is run through ``mdd_core.cli.main`` with ``eval`` added to its table, as the lead
registers it, so the one-line errors (exit code 2) are the ones users see.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch
from test_protocol import tiny_pipeline_with_codebook
from test_train_eval import TINY, write_assets, write_dataset

from mdd_core import cli
from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.evaluation.bundle import save_evaluator_bundle
from mdd_core.evaluation.data import evaluator_statistics
from mdd_core.evaluation.evaluator import MotionTextEvaluator
from mdd_core.evaluation.table import COLUMNS, markdown_table
from mdd_core.evaluation.words import WordVectorizer

QUICK = ["--replications", "2", "--pool", "8", "--diversity-times", "4", "--mm-repeats", "3", "--mm-times", "2",
         "--device", "cpu", "--quiet"]


@pytest.fixture(autouse=True)
def eval_command(monkeypatch):
    monkeypatch.setitem(cli.COMMANDS, "eval", ("mdd_core.eval_cmd", "score models with the standard "
                                                                               "protocol (Table 2)"))


@pytest.fixture(scope="module")
def parts(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    dataset = write_dataset(root / "ds")
    words = WordVectorizer.load(write_assets(root, dataset) / "words")
    torch.manual_seed(0)
    evaluator = MotionTextEvaluator(TINY)
    evaluator.set_normalisation(*evaluator_statistics(HumanML3DFolder(dataset)))
    save_evaluator_bundle(root / "evaluator", evaluator.eval(), words,
                          {"tagger": "lexicon", "word_vectors": "random 16-d test vectors", "max_text_len": 20},
                          {"dataset_name": "synthetic"})
    tiny_pipeline_with_codebook().save_pretrained(root / "model")
    return {"dataset": dataset, "evaluator": root / "evaluator", "model": root / "model"}


def _argv(parts, *extra):
    return ["eval", "--model", str(parts["model"]), "--dataset", str(parts["dataset"]), "--evaluator",
            str(parts["evaluator"]), *QUICK, *extra]


def test_eval_prints_the_table_and_writes_both_files(parts, tmp_path, capsys):
    out = tmp_path / "out"
    rc = cli.main(_argv(parts, "--rows", "real,vq,mdd,retrieval", "--scales", "0,2", "--steps", "2", "--out",
                        str(out)))
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert sorted(p.name for p in out.iterdir()) == ["results.json", "table.md"]  # no temporary files left
    table = (out / "table.md").read_text()
    header = table.splitlines()[0]
    assert header == "| Methods | " + " | ".join(h for _, h in COLUMNS) + " |"
    assert "R-Precision Top-1" in header and header.endswith("| MModality ↑ |")
    names = ["Real motion", "VQ-VAE (reconstruction)", "MDD (s = 0, 2 steps)", "MDD (s = 2, 2 steps)",
             "Retrieval (nearest training caption)"]
    body = [line.split(" | ")[0].lstrip("| ") for line in table.splitlines()[2:7]]
    assert body == names
    assert table in captured.out and "wrote" in captured.out
    assert "mdd train-eval on synthetic" in table and "Length regime: ground-truth lengths" in table
    assert "Replications: 2" in table and "chance level: top-1 0.125" in table
    data = json.loads((out / "results.json").read_text())
    assert [r["name"] for r in data["rows"]] == names
    assert data["options"]["replications"] == 2 and data["pooled_items"] == 8 and data["mm_texts"] == 8
    assert "ground-truth lengths" in data["length_regime"] and "train-eval" in data["evaluator"]
    assert markdown_table(data) == table  # results.json renders the same table
    real_cells = table.splitlines()[2].split(" | ")[1:]
    assert all(re.fullmatch(r"-?\d+\.\d{3} ±\d+\.\d{3}", c) for c in real_cells[:6]) and real_cells[6] == "- |"
    mdd = data["rows"][2]["metrics"]
    assert len(mdd["mmodality"]["values"]) == 2 and np.isfinite(mdd["fid"]["mean"])
    assert "mmodality" not in data["rows"][0]["metrics"]
    # the same command gives the same numbers
    assert cli.main(_argv(parts, "--rows", "real,vq,mdd,retrieval", "--scales", "0,2", "--steps", "2", "--out",
                          str(tmp_path / "again"))) == 0
    again = json.loads((tmp_path / "again" / "results.json").read_text())
    assert again["rows"] == data["rows"] and again["ground_truth"] == data["ground_truth"]


def test_real_and_vq_rows_need_no_pipeline_when_vq_is_given(parts, tmp_path, capsys):
    out = tmp_path / "vq"
    rc = cli.main(["eval", "--vq", str(parts["model"] / "vq_vae"), "--dataset", str(parts["dataset"]),
                   "--evaluator", str(parts["evaluator"]), *QUICK, "--no-physics", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    data = json.loads((out / "results.json").read_text())
    assert [r["name"] for r in data["rows"]] == ["Real motion", "VQ-VAE (reconstruction)"]
    assert "jitter_m_s2" not in data["rows"][0]["metrics"] and "Physical" not in (out / "table.md").read_text()


@pytest.mark.parametrize(("extra", "message"), [
    (["--rows", "real,gpt"], "--rows 'real,gpt': choose from real, vq, mdd, retrieval"),
    (["--scales", "-1"], "--scales '-1': expected comma-separated numbers >= 0"),
    (["--steps", "0"], "--steps '0': expected comma-separated whole numbers >= 1"),
    (["--steps", "11"], "--steps .* must be a whole number 1..10"),
    (["--replications", "0"], "--replications must be at least 1"),
    (["--mm-texts", "lots"], "--mm-texts 'lots': expected all, none or a number"),
    (["--mm-times", "3"], "--mm-times 3 must be below --mm-repeats 3"),
    (["--pool", "32"], "12 items do not fill one pool of 32"),
    (["--mm-texts", "100"], "MModality: 100 texts asked .*--mm-texts"),
    (["--glove", "."], "--glove and --evaluator-meta go with --official-evaluator"),
])  # fmt: skip
def test_bad_arguments_are_one_line_errors(parts, tmp_path, capsys, extra, message):
    out = tmp_path / "o"
    rc = cli.main(_argv(parts, *extra, "--out", str(out)))
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith("mdd eval: error: ") and re.search(message, err), err
    assert not out.exists()


@pytest.mark.parametrize(("argv", "message"), [
    (["--rows", "mdd"], "--rows mdd needs --model"),
    (["--rows", "retrieval"], "--rows retrieval needs --model"),
    ([], "--rows vq needs --vq"),  # without --model the default rows are real,vq
    (["--rows", "real", "--official-evaluator", "x"], "give exactly one of --evaluator"),
    (["--rows", "real", "--scales", "1"], "--scales and --steps apply to the mdd rows"),
])  # fmt: skip
def test_missing_sources_are_named(parts, capsys, argv, message):
    rc = cli.main(["eval", "--dataset", str(parts["dataset"]), "--evaluator", str(parts["evaluator"]), *argv])
    err = capsys.readouterr().err
    assert rc == 2 and message in err, err


def test_missing_folders_are_named(parts, tmp_path, capsys):
    rc = cli.main(["eval", "--dataset", str(parts["dataset"]), "--official-evaluator", str(tmp_path), "--rows", "real"])
    assert rc == 2 and "--official-evaluator needs --glove" in capsys.readouterr().err
    rc = cli.main(["eval", "--dataset", str(tmp_path / "none"), "--evaluator", str(parts["evaluator"]), "--rows",
                   "real"])
    assert rc == 2 and f"--dataset {tmp_path / 'none'}: folder not found" in capsys.readouterr().err
    rc = cli.main(["eval", "--dataset", str(parts["dataset"]), "--official-evaluator", str(tmp_path), "--glove",
                   str(tmp_path), "--rows", "real"])
    assert rc == 2 and "no finest.tar here" in capsys.readouterr().err


def test_the_official_evaluator_and_glove_folder_are_loaded_and_stated(parts, tmp_path, capsys):
    from test_evaluator import _write_official
    from test_words import _guo_folder

    from mdd_core.evaluation.evaluator import EvaluatorConfig

    torch.manual_seed(0)
    _, meta = _write_official(tmp_path, MotionTextEvaluator(EvaluatorConfig.t2m()))
    (tmp_path / "glove").mkdir()
    _guo_folder(tmp_path / "glove")
    out = tmp_path / "out"
    rc = cli.main(["eval", "--dataset", str(parts["dataset"]), "--official-evaluator", str(tmp_path / "t2m"),
                   "--evaluator-meta", str(meta), "--glove", str(tmp_path / "glove"), "--rows", "real", *QUICK,
                   "--replications", "1", "--no-physics", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    data = json.loads((out / "results.json").read_text())
    assert data["evaluator"].startswith("Guo et al.'s official evaluator") and "glove" in data["evaluator"]
    assert 0.0 <= data["rows"][0]["metrics"]["top1"]["mean"] <= 1.0
