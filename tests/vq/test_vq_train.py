import argparse
import json

import numpy as np
import pytest
import torch
from vq_helpers import tiny_config

from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.errors import CheckpointError, DatasetError
from mdd_core.training.logging import read_metrics
from mdd_core.vq import train
from mdd_core.vq.model import VQVAE
from mdd_core.vq.validation import mpjpe_mm


def _args(data, out, tmp_path, *extra):
    cfg = tmp_path / "tiny.json"
    if not cfg.exists():
        tiny_config().save(cfg)
    p = argparse.ArgumentParser()
    train.add_arguments(p)
    base = ["--data", str(data), "--out", str(out), "--config", str(cfg), "--batch-size", "8", "--steps", "20",
            "--warmup", "5", "--milestones", "15", "--val-every", "10", "--ckpt-every", "10", "--log-every", "5",
            "--no-progress", "--device", "cpu"]  # fmt: skip
    return p.parse_args([*base, *extra])


def test_train_vq_end_to_end(synthetic_dataset, tmp_path, capsys):
    assert train.run(_args(synthetic_dataset, tmp_path / "run", tmp_path, "--lr", "3e-3")) == 0
    model = VQVAE.from_pretrained(tmp_path / "run" / "model")
    mean, std = HumanML3DFolder(synthetic_dataset).mean_std()
    assert np.allclose(model.mean.numpy(), mean) and np.allclose(model.std.numpy(), std)
    rows = read_metrics(tmp_path / "run" / "metrics.jsonl")
    val = [r for r in rows if "val/mpjpe_mm" in r]
    assert [r["step"] for r in val] == [10, 20]
    assert all(np.isfinite(r["val/mpjpe_mm"]) and r["val/mpjpe_mm"] > 0 for r in val)
    train_rows = [r for r in rows if "loss" in r]
    assert {"rec", "commit", "positions", "perplexity", "usage", "alive", "lr"} <= set(train_rows[-1])
    assert train_rows[-1]["loss"] < train_rows[0]["loss"]
    assert "20 steps done" in capsys.readouterr().out


def test_train_vq_stop_and_resume_equals_straight(synthetic_dataset, tmp_path):
    assert train.run(_args(synthetic_dataset, tmp_path / "a", tmp_path)) == 0
    assert train.run(_args(synthetic_dataset, tmp_path / "b", tmp_path, "--stop-after", "10")) == 0
    assert not (tmp_path / "b" / "model").exists()
    assert train.run(_args(synthetic_dataset, tmp_path / "b", tmp_path, "--resume")) == 0
    a = VQVAE.from_pretrained(tmp_path / "a" / "model").state_dict()
    b = VQVAE.from_pretrained(tmp_path / "b" / "model").state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_codebook_usage_stays_high_on_synthetic_data(synthetic_dataset, tmp_path):
    """EMA + reset keep most codes in use (real CMU data: the next test)."""
    assert train.run(_args(synthetic_dataset, tmp_path / "run", tmp_path, "--steps", "40")) == 0
    last = [r for r in read_metrics(tmp_path / "run" / "metrics.jsonl") if "perplexity" in r][-1]
    # 8 windows x 16 tokens = 128 vectors a batch over 32 codes
    assert last["perplexity"] > 8 and last["alive"] > 0.5




def test_codebook_usage_stays_high_on_real_cmu_data(cmu_corpus, tmp_path):
    """EMA + dead-code reset on real CMU motion: after a short run every code is alive and the
    batch perplexity uses a good share of the codebook (32 codes here)."""
    args = _args(cmu_corpus, tmp_path / "run", tmp_path, "--steps", "60", "--batch-size", "32", "--val-clips", "16",
                 "--val-every", "60", "--ckpt-every", "60")  # fmt: skip
    assert train.run(args) == 0
    rows = read_metrics(tmp_path / "run" / "metrics.jsonl")
    last = [r for r in rows if "perplexity" in r][-1]
    assert last["alive"] >= 0.9 and last["perplexity"] > 32 / 4, json.dumps(last)
    val = [r for r in rows if any(k.startswith("val") for k in r)]
    assert val, "validation (MPJPE on recovered joints) did not run"


def test_mpjpe_definitions():
    gt = torch.zeros(5, 22, 3)
    pred = gt.clone()
    pred[:, 3, 0] = 0.010  # one joint 10 mm off
    aligned, glob = mpjpe_mm(pred, gt)
    assert np.isclose(aligned, 10 / 22) and np.isclose(glob, 10 / 22)
    aligned, glob = mpjpe_mm(gt + torch.tensor([0.1, 0.0, 0.0]), gt)  # a global shift
    assert np.isclose(aligned, 0, atol=1e-6) and np.isclose(glob, 100)


def test_init_starts_from_a_trained_model_with_the_dataset_normalisation(synthetic_dataset, tmp_path):
    assert train.run(_args(synthetic_dataset, tmp_path / "a", tmp_path, "--steps", "10")) == 0
    start = VQVAE.from_pretrained(tmp_path / "a" / "model")
    start.set_normalization(start.mean + 1.0, start.std * 2.0)  # as if it came from another dataset
    start.save_pretrained(tmp_path / "start")
    model = train._initial_model(train.VQTrainOptions(init=str(tmp_path / "start")), start.config.input_dim)
    assert all(torch.equal(v, start.state_dict()[k]) for k, v in model.state_dict().items())
    assert train.run(_args(synthetic_dataset, tmp_path / "b", tmp_path, "--steps", "10", "--init",
                           str(tmp_path / "start"))) == 0
    tuned = VQVAE.from_pretrained(tmp_path / "b" / "model")
    mean, _ = HumanML3DFolder(synthetic_dataset).mean_std()
    assert np.allclose(tuned.mean.numpy(), mean)
    with pytest.raises(CheckpointError, match="folder not found"):
        train.run(_args(synthetic_dataset, tmp_path / "c", tmp_path, "--init", str(tmp_path / "missing")))


def test_errors_name_the_input(synthetic_dataset, tmp_path):
    with pytest.raises(DatasetError, match="no train clip"):
        train.run(_args(synthetic_dataset, tmp_path / "r", tmp_path, "--window", "400"))
    tiny_config(input_dim=251).save(tmp_path / "kit.json")
    with pytest.raises(ValueError, match="input_dim 251"):
        train.run(_args(synthetic_dataset, tmp_path / "r", tmp_path, "--config", str(tmp_path / "kit.json")))


def test_train_vq_gpu_options_on_cpu_and_the_resume_check(synthetic_dataset, tmp_path, capsys):
    fast = ("--steps", "10", "--val-every", "0", "--precision", "bf16", "--workers", "1")
    assert train.run(_args(synthetic_dataset, tmp_path / "run", tmp_path, *fast, "--stop-after", "5")) == 0
    rows = [r for r in read_metrics(tmp_path / "run" / "metrics.jsonl") if "loss" in r]
    assert [(r["batch"], r["world_size"], r["rank_batch"]) for r in rows] == [(8, 1, 8)]
    with pytest.raises(CheckpointError, match="batch_size 8 -> 4"):
        train.run(_args(synthetic_dataset, tmp_path / "run", tmp_path, *fast, "--resume", "--batch-size", "4"))
    assert train.run(_args(synthetic_dataset, tmp_path / "run", tmp_path, *fast, "--resume", "--batch-size", "4",
                           "--allow-changes")) == 0
    assert "10 steps done" in capsys.readouterr().out


def test_train_vq_from_python_options_equals_the_command(synthetic_dataset, tmp_path):
    """Python callers build VQTrainOptions; the command's flags give the same options and the same weights."""
    cfg = tmp_path / "tiny.json"
    tiny_config().save(cfg)
    opts = train.VQTrainOptions(data=str(synthetic_dataset), config=str(cfg), batch_size=8, steps=6, warmup=2,
                                milestones=(4,), val_every=0, ckpt_every=3, log_every=3)
    result = train.train_vq(opts, tmp_path / "py", device="cpu", progress=False)
    assert (result.step, result.interrupted, result.is_main) == (6, False, True)
    args = _args(synthetic_dataset, tmp_path / "cli", tmp_path, "--steps", "6", "--warmup", "2", "--milestones", "4",
                 "--val-every", "0", "--ckpt-every", "3", "--log-every", "3")
    assert train.VQTrainOptions.from_args(args) == opts
    assert train.run(args) == 0
    a = VQVAE.from_pretrained(tmp_path / "py" / "model").state_dict()
    b = VQVAE.from_pretrained(tmp_path / "cli" / "model").state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
