"""Two gloo processes on CPU, launched like torchrun (env vars), against one process.

Consistent means: (1) both ranks end with bit-identical weights and codebook; (2) the 2-process
run equals the 1-process run with the same global batch up to float rounding (the losses are
means, DDP averages gradients, the quantizer sums its EMA statistics over ranks and takes reset
candidates from the rank-ordered global batch; the task has no dropout and no tiling noise).
"""

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from training_helpers import states_equal

from mdd_core.io import load_tensors

HERE = Path(__file__).parent
REPO = HERE.parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch(out, rank, world, port):
    env = {
        **os.environ,
        "PYTHONPATH": f"{REPO}{os.pathsep}{HERE}",
        "RANK": str(rank), "LOCAL_RANK": str(rank), "WORLD_SIZE": str(world),
        "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port),
    }  # fmt: skip
    cmd = [sys.executable, str(HERE / "loop_worker.py"), "--out", str(out), "--steps", "8", "--no-noise"]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


@pytest.mark.slow  # ~10 s: three subprocess runs
def test_two_gloo_ranks_agree_with_each_other_and_with_one_process(tmp_path):
    port = _free_port()
    procs = [_launch(tmp_path / "ddp", r, 2, port) for r in range(2)] + [_launch(tmp_path / "single", 0, 1, port)]
    for p in procs:
        assert p.wait(120) == 0, p.stdout.read().decode()
    r0 = load_tensors(tmp_path / "ddp" / "final_rank0.safetensors")
    r1 = load_tensors(tmp_path / "ddp" / "final_rank1.safetensors")
    single = load_tensors(tmp_path / "single" / "final_rank0.safetensors")
    assert states_equal(r0, r1) == []  # same codebook, EMA statistics and weights on every rank
    assert bool(r0["quantizer.initialised"])
    for k in r0:
        assert torch.allclose(r0[k].float(), single[k].float(), rtol=1e-4, atol=1e-5), k
    # the reset path really ran: some codes were reset from the gathered batch
    assert not torch.equal(r0["quantizer.codebook"], r0["quantizer.code_sum"] / r0["quantizer.code_count"][:, None])
