"""The CPU run of ``benchmarks/train_speed.py`` (the GPU run uses the same code at the paper's sizes)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_tiny_cpu_run_times_both_models_in_both_precisions(tmp_path):
    out = tmp_path / "speed.json"
    cmd = [sys.executable, str(REPO / "benchmarks" / "train_speed.py"), "--size", "tiny", "--batch", "4",
           "--steps", "1", "--warmup", "1", "--device", "cpu", "--peak-tflops", "fp32=1,bf16=2", "--json", str(out)]
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = json.loads(out.read_text())
    assert [(r["model"], r["precision"]) for r in rows] == [
        ("vq", "fp32"), ("vq", "bf16"), ("denoiser", "fp32"), ("denoiser", "bf16")]
    for r in rows:
        assert r["batch"] == 4 and r["device"] == "cpu" and r["steps_per_s"] > 0 and r["gflops_per_step"] > 0
        assert r["samples_per_s"] == r["steps_per_s"] * 4
        assert r["utilisation"] == r["tflops_per_s"] / (1.0 if r["precision"] == "fp32" else 2.0)
    assert "| vq | 0.1 M | 4 | bf16 |" in done.stdout
