"""The loop's options for GPUs, exercised on CPU: autocast (bf16, fp16 + GradScaler), TF32, torch.compile,
DataLoader workers, deferred host syncs, honest logs and the resume check."""

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from training_helpers import batch_fn, loop_config, make_loss_fn, states_equal, tiny_vq

from mdd_core.errors import CheckpointError
from mdd_core.training.checkpoint import latest_checkpoint, read_checkpoint
from mdd_core.training.logging import read_metrics
from mdd_core.training.loop import LoopConfig, fit

HERE = Path(__file__).parent
REPO = HERE.parents[1]


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _run(out, resume=False, stop_after=None, get_batch=None, loss_fn=None, allow_changes=False, **cfg):
    model = tiny_vq()
    result = fit(model, loss_fn or make_loss_fn(), get_batch or batch_fn(), loop_config(batch_size=8, **cfg), out,
                 resume=resume, stop_after=stop_after, allow_changes=allow_changes)
    return model, result


@pytest.mark.parametrize("precision", ["bf16", "fp16"])
def test_mixed_precision_trains_near_float32_and_resumes_exactly(tmp_path, precision):
    full, r32 = _run(tmp_path / "fp32", total_steps=6)
    mixed, r = _run(tmp_path / "mixed", total_steps=6, precision=precision)
    assert r.step == 6
    diffs = states_equal(full.state_dict(), mixed.state_dict())
    assert diffs  # autocast really ran: the weights are not float32's
    for k, v in full.state_dict().items():
        assert mixed.state_dict()[k].dtype == v.dtype  # the weights and the codebook stay float32
        if v.is_floating_point() and not k.startswith("quantizer."):  # code choices may differ: discrete
            assert torch.allclose(mixed.state_dict()[k], v, rtol=0.1, atol=0.05), k
    assert r.metrics["loss"] == pytest.approx(r32.metrics["loss"], rel=0.05)
    _run(tmp_path / "b", total_steps=6, precision=precision, stop_after=3)
    resumed, _ = _run(tmp_path / "b", total_steps=6, precision=precision, resume=True)
    assert states_equal(mixed.state_dict(), resumed.state_dict()) == []
    _, _, meta = read_checkpoint(latest_checkpoint(tmp_path / "b" / "checkpoints"))
    assert ("grad_scaler" in meta) == (precision == "fp16")


def test_the_quantizer_stays_float32_under_autocast():
    model = tiny_vq()
    model.train()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        x_rec, commit, _ = model(torch.randn(2, 16, 263))
    assert commit.dtype == torch.float32 and x_rec.dtype == torch.bfloat16
    assert model.quantizer.code_sum.dtype == torch.float32 and bool(model.quantizer.initialised)


def test_loader_workers_give_the_same_run(tmp_path):
    plain, _ = _run(tmp_path / "a", total_steps=6)
    workers, _ = _run(tmp_path / "b", total_steps=6, num_workers=2, prefetch=2)
    assert states_equal(plain.state_dict(), workers.state_dict()) == []


@pytest.mark.slow  # 2-4 s: torch.compile's first compile of the step
def test_compile_and_tf32_options(tmp_path):
    seen = []
    inner = make_loss_fn()

    def loss_fn(model, x):
        seen.append(torch.backends.cuda.matmul.allow_tf32)
        return inner(model, x)

    before = torch.backends.cuda.matmul.allow_tf32
    plain, _ = _run(tmp_path / "a", total_steps=3)
    compiled, _ = _run(tmp_path / "b", total_steps=3, compile=True, compile_backend="eager", tf32=True,
                       loss_fn=loss_fn)
    assert seen == [True] * 3 and torch.backends.cuda.matmul.allow_tf32 == before  # set for the run, then restored
    for k, v in plain.state_dict().items():
        assert torch.allclose(compiled.state_dict()[k].float(), v.float(), rtol=1e-5, atol=1e-6), k
    assert all(not k.startswith("_orig_mod") for k in read_checkpoint(latest_checkpoint(tmp_path / "b" /
                                                                                         "checkpoints"))[0])


def test_logs_say_the_batch_and_world_size(tmp_path, capsys):
    _run(tmp_path, total_steps=4, log_every=2, progress=True)
    rows = read_metrics(tmp_path / "metrics.jsonl")
    assert [r["step"] for r in rows] == [2, 4]
    for r in rows:
        assert (r["batch"], r["world_size"], r["rank_batch"]) == (8, 1, 8)
        assert r["samples_per_s"] == pytest.approx(8 * r["steps_per_s"])
        assert isinstance(r["loss"], float)
    assert "global batch 8 = 1 x 8 per process" in capsys.readouterr().out


def test_non_finite_loss_is_caught_at_the_next_log_step_before_any_checkpoint(tmp_path):
    inner = make_loss_fn()
    calls = []

    def loss_fn(model, x):
        calls.append(1)
        loss, parts = inner(model, x)
        return (loss * float("nan") if len(calls) == 3 else loss), parts

    with pytest.raises(FloatingPointError, match="step 2: loss is not finite"):
        _run(tmp_path, loss_fn=loss_fn, log_every=4, ckpt_every=4)
    assert len(calls) == 4 and latest_checkpoint(tmp_path / "checkpoints") is None


@pytest.mark.parametrize(("change", "message"), [({"batch_size": 16}, "batch_size 8 -> 16"),
                                                 ({"milestones": (7,)}, "milestones"),
                                                 ({"lr": 2e-3}, "lr 0.001 -> 0.002"),
                                                 ({"schedule": "cosine", "total_steps": 20}, "total_steps 12 -> 20")])
def test_resume_refuses_another_batch_or_schedule_unless_allowed(tmp_path, change, message):
    first = {"schedule": "cosine"} if change.get("schedule") == "cosine" else {}
    _run(tmp_path, stop_after=4, **first)
    cfg = {**loop_config(batch_size=8, **first).to_dict(), **change}
    with pytest.raises(CheckpointError, match=message):
        fit(tiny_vq(), make_loss_fn(), batch_fn(), LoopConfig.from_dict(cfg), tmp_path, resume=True)
    result = fit(tiny_vq(), make_loss_fn(), batch_fn(), LoopConfig.from_dict(cfg), tmp_path, resume=True,
                 allow_changes=True)
    assert result.step == cfg["total_steps"]
    # what may change freely: precision, workers, logging; the length of a run whose lr curve ignores it
    _run(tmp_path / "other", stop_after=4)
    _, r = _run(tmp_path / "other", resume=True, precision="bf16", log_every=3, total_steps=16)
    assert r.step == 16


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch(out, rank, world, port, *extra):
    env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{HERE}", "RANK": str(rank), "LOCAL_RANK": str(rank),
           "WORLD_SIZE": str(world), "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)}  # fmt: skip
    cmd = [sys.executable, str(HERE / "loop_worker.py"), "--out", str(out), "--steps", "4", "--no-noise", *extra]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


@pytest.mark.slow
def test_two_ranks_log_the_all_reduced_loss_and_refuse_unshared_folders(tmp_path):
    port = _free_port()
    procs = [_launch(tmp_path / "ddp", r, 2, port) for r in range(2)] + [_launch(tmp_path / "one", 0, 1, port)]
    for p in procs:
        assert p.wait(120) == 0, p.stdout.read().decode()
    ddp, one = (read_metrics(tmp_path / name / "metrics.jsonl") for name in ("ddp", "one"))
    assert [(r["batch"], r["world_size"], r["rank_batch"]) for r in ddp] == [(8, 2, 4)] * 4
    for a, b in zip(ddp, one, strict=True):  # the mean over ranks is the global batch's loss, not rank 0's share
        assert a["loss"] == pytest.approx(b["loss"], rel=1e-4)
    # two "nodes" that do not share --out: one clear error on both ranks, no hang
    port = _free_port()
    procs = [_launch(tmp_path / f"node{r}", r, 2, port) for r in range(2)]
    outputs = [(p.wait(120), p.stdout.read().decode()) for p in procs]
    assert all(rc != 0 for rc, _ in outputs)
    assert all("filesystem shared by all nodes" in text for _, text in outputs)
