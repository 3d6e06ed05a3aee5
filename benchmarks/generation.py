"""Generation speed of ``MDDPipeline`` against baselines measured in the same run (PERF.md).

    .venv/bin/python benchmarks/generation.py            # 2 threads, CPU, as PERF.md measures
    .venv/bin/python benchmarks/generation.py --device cuda

Cases (random weights: compute does not depend on training), median of ``--repeats`` after a warm-up:

* ``matmul``: a 1024^3 float32 matmul, the machine's attainable FLOP rate (utilisation baseline);
* ``paper forward``: one guided forward of the authors' 17 x 768 denoiser (batch 2 x 50 tokens,
  77 text tokens of 512-d: 33.1 GFLOP), the unit PERF.md's peer table is built on;
* ``default forward``: one guided forward of the default denoiser for 4 samples (batch 8 x 49);
* ``default pipeline, N steps``: the whole call (text encoder, sampling, VQ decoding, joints) for
  4 samples x 196 frames with guidance, N = 100 and 20. Targets: <= 1.5 s and <= 0.3 s on 2 cores.

``--matrix`` adds the latency grid of issue 9: 1, 4 and 16 samples of 196 frames at 100, 50, 20
and 10 steps for the configurations in ``--configs`` (default, paper), each as a ratio to the
100-step run of the same configuration and sample count measured in the same process; and the
FLOPs of one guided forward counted by ``torch.utils.flop_counter`` next to the analytic count.

Each line prints the time, the ratio to the paper forward measured here, GFLOP, utilisation of the
measured matmul rate, and the process's peak memory so far. Other processes on the machine slow
everything down (PERF.md); the ratios are what compare across runs.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mdd_core.diffusion.denoiser import Denoiser, DenoiserConfig  # noqa: E402
from mdd_core.diffusion.schedule import MaskReplaceSchedule  # noqa: E402
from mdd_core.pipeline import MDDPipeline  # noqa: E402
from mdd_core.text.hsa import HSAConfig, HSATextEncoder  # noqa: E402
from mdd_core.vq.model import VQVAE, VQVAEConfig  # noqa: E402


def forward_flops(c: DenoiserConfig, batch: int, tokens: int, text: int, with_text_kv: bool = True) -> float:
    """Multiply-adds x 2 of one denoiser forward (AdaLN, attention, MLP, head; the text's keys/values optional)."""
    d, n, L, m = c.width, batch * tokens, text, c.mlp_ratio * c.width
    per_layer = (2 * n * d * 3 * d + 4 * batch * tokens * tokens * d + 2 * n * d * d  # self-attention
                 + 2 * n * d * d + 4 * batch * tokens * L * d + 2 * n * d * d  # cross-attention (q, attn, proj)
                 + 4 * n * d * m  # MLP
                 + 2 * 2 * batch * d * 2 * d)  # two AdaLN projections of the timestep
    if with_text_kv:
        per_layer += 2 * batch * L * c.condition_dim * 2 * d
    return c.num_layers * per_layer + 2 * n * d * c.num_codes


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn, repeats: int, device: torch.device) -> float:
    fn()  # warm-up
    sync(device)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def peak_memory_mb(device: torch.device) -> str:
    if device.type == "cuda":
        return f"{torch.cuda.max_memory_allocated(device) / 2**20:.0f} MiB GPU"
    return f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB RSS"


def guided_forward(denoiser: Denoiser, samples: int, tokens: int, text: int, device: torch.device):
    c = denoiser.config
    gen = torch.Generator().manual_seed(0)
    x = torch.randint(0, c.num_codes + 1, (2 * samples, tokens), generator=gen).to(device)
    cond = torch.randn(2 * samples, text, c.condition_dim, generator=gen).to(device)
    t = torch.full((2 * samples,), 50, device=device)
    return lambda: denoiser(x, t, cond)


def default_pipeline(device: torch.device, config: str = "default") -> MDDPipeline:
    """A pipeline with random weights: the default sizes, or the paper's denoiser and VQ-VAE (with the
    default MiniLM text side projected to the paper's 512-d condition)."""
    torch.manual_seed(0)
    if config == "paper":
        text = HSATextEncoder(HSAConfig(output_dim=DenoiserConfig.paper().condition_dim))
        den, vq = DenoiserConfig.paper(), VQVAEConfig.paper()
    else:
        text, den, vq = HSATextEncoder(HSAConfig.default()), DenoiserConfig.default(), VQVAEConfig.default()
    pipe = MDDPipeline(VQVAE(vq), text, Denoiser(den), MaskReplaceSchedule(num_codes=den.num_codes))
    pipe.set_progress_bar_config(disable=True)
    return pipe.to(device)


def counted_flops(denoiser: Denoiser, samples: int, tokens: int, text: int, device: torch.device) -> float:
    """FLOPs of one guided forward as torch's flop counter sees them (matmuls and attention)."""
    from torch.utils.flop_counter import FlopCounterMode

    fn = guided_forward(denoiser, samples, tokens, text, device)
    with FlopCounterMode(display=False) as counter:
        fn()
    return float(counter.get_total_flops())


def latency_matrix(configs: list[str], device: torch.device, repeats: int, sample_counts=(1, 4, 16)) -> None:
    prompt = "a person walks forward and waves with the right hand"
    for config in configs:
        pipe = default_pipeline(device, config)
        n_text = len(pipe.text_encoder.tokenize([prompt])["input_ids"][0])
        c = pipe.denoiser.config
        analytic = forward_flops(c, 8, 49, n_text)
        counted = counted_flops(pipe.denoiser, 4, 49, n_text, device)
        print(f"\n{config}: {c.num_layers} x {c.width}; one guided forward for 4 samples: {analytic / 1e9:.2f} GFLOP "
              f"analytic, {counted / 1e9:.2f} GFLOP counted by torch")
        print(f"{'samples':>7s} {'steps':>5s} {'seconds':>9s} {'x 100 steps':>11s}  peak memory")
        for samples in sample_counts:
            base = None
            for steps in (100, 50, 20, 10):
                def call(samples=samples, steps=steps, pipe=pipe):
                    return pipe(prompt, length=196, samples=samples, scale=2.5, steps=steps, seed=0)
                seconds = timed(call, repeats, device)
                base = base or seconds
                print(f"{samples:7d} {steps:5d} {seconds:9.3f} {seconds / base:11.2f}  {peak_memory_mb(device)}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--device", default="cpu")
    p.add_argument("--skip-paper", action="store_true", help="leave out the 197 M-parameter paper forward")
    p.add_argument("--matrix", action="store_true", help="also the 1/4/16 samples x 100/50/20/10 steps grid")
    p.add_argument("--configs", default="default", help="configurations of the grid: default, paper (comma list)")
    p.add_argument("--samples", default="1,4,16", help="sample counts of the grid (default: 1,4,16)")
    args = p.parse_args(argv)
    device = torch.device(args.device)
    torch.set_num_threads(args.threads)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU, {args.threads} threads"
    print(f"generation benchmark: {name}, torch {torch.__version__}, load average {load:.2f} "
          f"(other processes slow every case; compare the ratios)")
    rows: list[tuple[str, float, float]] = []

    with torch.inference_mode():
        a = torch.randn(1024, 1024, device=device)
        b = torch.randn(1024, 1024, device=device)
        matmul_s = timed(lambda: a @ b, max(args.repeats, 5), device)
        peak = 2 * 1024**3 / matmul_s
        rows.append(("matmul 1024^3 float32", matmul_s, 2 * 1024**3))

        baseline = None
        if not args.skip_paper:
            torch.manual_seed(0)
            paper = Denoiser(DenoiserConfig.paper()).to(device).eval()
            baseline = timed(guided_forward(paper, 1, 50, 77, device), args.repeats, device)
            rows.append(("paper forward, guided, batch 2 x 50 (+77 text)", baseline,
                         forward_flops(paper.config, 2, 50, 77)))
            del paper

        pipe = default_pipeline(device)
        n_text = len(pipe.text_encoder.tokenize(["a person walks forward and waves with the right hand"])
                     ["input_ids"][0])
        c = pipe.denoiser.config
        rows.append(("default forward, guided, 4 samples (batch 8 x 49)",
                     timed(guided_forward(pipe.denoiser, 4, 49, n_text, device), args.repeats, device),
                     forward_flops(c, 8, 49, n_text)))
        for steps in (100, 20):
            def call(steps=steps):
                return pipe("a person walks forward and waves with the right hand", length=196, samples=4,
                            scale=2.5, steps=steps, seed=0)
            text_kv = c.num_layers * 2 * 8 * n_text * c.condition_dim * 2 * c.width  # once per call
            flops = steps * forward_flops(c, 8, 49, n_text, with_text_kv=False) + text_kv
            rows.append((f"default pipeline, 4 x 196 frames, guided, {steps} steps", timed(call, args.repeats, device),
                         flops))

    print(f"{'case':58s} {'seconds':>9s} {'x paper fwd':>11s} {'GFLOP':>8s} {'util':>6s}  peak memory")
    for label, seconds, flops in rows:
        ratio = f"{seconds / baseline:11.2f}" if baseline else f"{'-':>11s}"
        util = flops / seconds / peak
        print(f"{label:58s} {seconds:9.4f} {ratio} {flops / 1e9:8.2f} {util:6.0%}  {peak_memory_mb(device)}")
    print(f"matmul rate measured: {peak / 1e9:.0f} GFLOP/s; targets (PERF.md, 2 cores): 100 steps <= 1.5 s, "
          "20 steps <= 0.3 s")
    if args.matrix:
        with torch.inference_mode():
            latency_matrix([c.strip() for c in args.configs.split(",") if c.strip()], device, max(1, args.repeats),
                           tuple(int(n) for n in args.samples.split(",")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
