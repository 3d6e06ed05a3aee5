import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from training_helpers import batch_fn, loop_config, make_loss_fn, states_equal, tiny_vq

from mdd_core.errors import CheckpointError
from mdd_core.io import load_tensors
from mdd_core.training.checkpoint import latest_checkpoint, read_checkpoint
from mdd_core.training.logging import read_metrics
from mdd_core.training.loop import fit
from mdd_core.vq.model import VQVAE

HERE = Path(__file__).parent
REPO = HERE.parents[1]


def _run(out, resume=False, stop_after=None, **cfg):
    model = tiny_vq()
    result = fit(model, make_loss_fn(), batch_fn(), loop_config(**cfg), out, resume=resume, stop_after=stop_after)
    return model, result


def test_resume_is_bit_identical(tmp_path):
    straight, r = _run(tmp_path / "a")
    assert r.step == 12 and not r.interrupted
    part, r1 = _run(tmp_path / "b", stop_after=5)
    assert r1.step == 5 and latest_checkpoint(tmp_path / "b" / "checkpoints").name == "step_00000005"
    resumed, r2 = _run(tmp_path / "b", resume=True)
    assert r2.step == 12
    assert states_equal(straight.state_dict(), resumed.state_dict()) == []
    # the optimiser moments too
    _, sa, _ = read_checkpoint(latest_checkpoint(tmp_path / "a" / "checkpoints"))
    _, sb, _ = read_checkpoint(latest_checkpoint(tmp_path / "b" / "checkpoints"))
    assert states_equal({k: v for k, v in sa.items() if k.startswith("optimizer/")},
                        {k: v for k, v in sb.items() if k.startswith("optimizer/")}) == []  # fmt: skip
    # and the log holds each step once, as the straight run's
    steps = [row["step"] for row in read_metrics(tmp_path / "b" / "metrics.jsonl")]
    assert steps == list(range(1, 13))


def test_resume_with_ema_weights(tmp_path):
    straight, _ = _run(tmp_path / "a", ema_decay=0.9)
    _run(tmp_path / "b", ema_decay=0.9, stop_after=7)
    _run(tmp_path / "b", ema_decay=0.9, resume=True)
    _, sa, _ = read_checkpoint(latest_checkpoint(tmp_path / "a" / "checkpoints"))
    _, sb, _ = read_checkpoint(latest_checkpoint(tmp_path / "b" / "checkpoints"))
    ema_a = {k: v for k, v in sa.items() if k.startswith("ema/")}
    assert ema_a and states_equal(ema_a, {k: v for k, v in sb.items() if k.startswith("ema/")}) == []
    assert not torch.equal(ema_a["ema/decoder.model.0.weight"], straight.decoder.model[0].weight.detach())


def test_checkpoint_is_a_model_folder(tmp_path):
    model, _ = _run(tmp_path, total_steps=4)
    loaded = VQVAE.from_pretrained(latest_checkpoint(tmp_path / "checkpoints"))
    assert states_equal(loaded.state_dict(), model.state_dict()) == []


def test_an_earlier_run_is_not_overwritten_without_resume(tmp_path):
    _run(tmp_path, total_steps=4)
    with pytest.raises(CheckpointError, match="earlier run"):
        _run(tmp_path, total_steps=4)


def test_resume_into_another_model_is_refused(tmp_path):
    _run(tmp_path, total_steps=4)
    other = torch.nn.Linear(2, 2)
    with pytest.raises(CheckpointError, match="do not match"):
        fit(other, make_loss_fn(), batch_fn(), loop_config(), tmp_path, resume=True)


def test_sigterm_saves_a_checkpoint_and_stops(tmp_path):
    inner = make_loss_fn()
    calls = []

    def loss_fn(model, x):
        calls.append(1)
        if len(calls) == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return inner(model, x)

    result = fit(tiny_vq(), loss_fn, batch_fn(), loop_config(ckpt_every=100), tmp_path)
    assert result.interrupted and result.step == 3
    assert latest_checkpoint(tmp_path / "checkpoints").name == "step_00000003"
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handler restored


def test_validation_runs_in_eval_mode_and_decides_nothing(tmp_path):
    seen = []

    def validate(model, step):
        seen.append((step, model.training))
        return {"val/score": float(step)}

    fit(tiny_vq(), make_loss_fn(), batch_fn(), loop_config(val_every=5), tmp_path, validate=validate)
    assert seen == [(5, False), (10, False), (12, False)]
    rows = [r for r in read_metrics(tmp_path / "metrics.jsonl") if "val/score" in r]
    assert [r["step"] for r in rows] == [5, 10, 12]
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir() if p.is_dir()) == [
        "step_00000008", "step_00000012"
    ]  # fmt: skip


def test_non_finite_loss_stops_with_an_error(tmp_path):
    def loss_fn(model, x):
        loss, parts = make_loss_fn()(model, x)
        return loss * float("nan"), parts

    with pytest.raises(FloatingPointError, match="step 0"):
        fit(tiny_vq(), loss_fn, batch_fn(), loop_config(), tmp_path)


def _worker(out, *extra):
    env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{HERE}", "WORLD_SIZE": "1", "RANK": "0"}
    cmd = [sys.executable, str(HERE / "loop_worker.py"), "--out", str(out), *extra]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


@pytest.mark.slow  # ~28 s: subprocess runs killed and restarted
def test_sigkill_loses_nothing_beyond_the_last_checkpoint(tmp_path):
    args = ["--steps", "30", "--ckpt-every", "5", "--sleep", "0.04"]
    straight = _worker(tmp_path / "straight", *args)
    victim = _worker(tmp_path / "killed", *args)
    ckpts = tmp_path / "killed" / "checkpoints"
    deadline = time.time() + 60
    while time.time() < deadline:
        folder = latest_checkpoint(ckpts) if (ckpts / "latest").is_file() else None
        if folder is not None and folder.name >= "step_00000010":
            break
        assert victim.poll() is None, victim.stdout.read().decode()
        time.sleep(0.02)
    time.sleep(0.1)  # kill between checkpoints
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    killed_at = read_checkpoint(latest_checkpoint(ckpts))[2]["step"]
    assert 10 <= killed_at < 30
    resumed = _worker(tmp_path / "killed", *args, "--resume")
    assert resumed.wait(60) == 0, resumed.stdout.read().decode()
    assert straight.wait(60) == 0, straight.stdout.read().decode()
    a = load_tensors(tmp_path / "straight" / "final_rank0.safetensors")
    b = load_tensors(tmp_path / "killed" / "final_rank0.safetensors")
    assert states_equal(a, b) == []
    steps = [json.loads(line)["step"] for line in (tmp_path / "killed" / "metrics.jsonl").read_text().splitlines()]
    assert steps == list(range(1, 31))


class _TwoGroups(torch.nn.Module):
    """Two parameters; the second asks for a tenth of the learning rate."""

    def __init__(self) -> None:
        super().__init__()
        self.fast = torch.nn.Parameter(torch.zeros(4))
        self.slow = torch.nn.Parameter(torch.zeros(4))

    def optimizer_param_groups(self) -> list[dict]:
        return [{"params": [self.fast]}, {"params": [self.slow], "lr_scale": 0.1}]


def test_parameter_groups_scale_the_learning_rate(tmp_path):
    model = _TwoGroups()

    def loss_fn(m, _batch):
        loss = m.fast.sum() + m.slow.sum()
        return loss, {"loss": loss.detach()}

    cfg = loop_config(total_steps=1, lr=1e-2, warmup_steps=0, weight_decay=0.0, grad_clip=0.0)
    fit(model, loss_fn, lambda step: None, cfg, tmp_path / "run")
    # AdamW's first step moves every element by lr (gradient / its own magnitude)
    torch.testing.assert_close(model.fast.detach(), torch.full((4,), -1e-2), rtol=1e-3, atol=0)
    torch.testing.assert_close(model.slow.detach(), torch.full((4,), -1e-3), rtol=1e-3, atol=0)
