"""Training speed of the paper's VQ-VAE and denoiser through the project's loop: steps/s, samples/s, TFLOP/s.

    .venv/bin/python benchmarks/train_speed.py                       # GPU: paper sizes, fp32 and bf16, batch 256/1024
    .venv/bin/python benchmarks/train_speed.py --size tiny --batch 4 --steps 2 --device cpu   # the CI run
    .venv/bin/python benchmarks/train_speed.py --flops-only --batch 4 --device cpu            # FLOPs per sample only

Each case runs ``mdd_core.training.loop.fit`` (AdamW, the step schedule, autocast, the once-per-log host
sync, a checkpoint at the end) on synthetic batches of the real shapes: VQ-VAE windows (B, 64, 263);
denoiser tokens (B, 50) with lengths 10..50 and cached text states (B, 4 layers, 24 tokens, 512) through
the HSA head, the mask-and-replace schedule's loss with importance sampling, gradient clipping 0.5.
Batches are made beforehand (two per case, pinned on CUDA) and cycled, so the figure is the model's
step, the host-to-device copy included, without the data pipeline. ``steps/s`` is timed between two
log rows after ``--warmup`` steps (which absorb cuDNN autotuning and torch.compile). FLOPs of one
step (forward + backward) come from ``torch.utils.flop_counter``; utilisation is achieved TFLOP/s over
``--peak-tflops`` when given (e.g. H100 SXM dense: 989 bf16, 67 fp32 without TF32, 495 TF32) and,
on CUDA with ``pynvml`` installed, the driver's GPU-busy percentage at the end of the run.
The denoiser's loss here keeps the importance statistics on the device with no per-step history
update; ``mdd train``'s trainer also copies them to the host each step, which this does not measure.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from mdd_core.diffusion.denoiser import Denoiser, DenoiserConfig
from mdd_core.diffusion.importance import TimestepSampler
from mdd_core.diffusion.schedule import MaskReplaceSchedule, ScheduleConfig
from mdd_core.text.hsa import HSAHead
from mdd_core.training.ddp import DistInfo
from mdd_core.training.logging import read_metrics
from mdd_core.training.loop import LoopConfig, fit
from mdd_core.vq.losses import vq_loss
from mdd_core.vq.model import VQVAE, VQVAEConfig

WINDOW, TOKENS, TEXT_LAYERS, TEXT_TOKENS, TEXT_DIM = 64, 50, 4, 24, 512


def vq_case(size: str, batch: int, device: torch.device):
    config = VQVAEConfig.paper() if size == "paper" else VQVAEConfig(width=32, code_dim=16, nb_code=32, depth=1)
    torch.manual_seed(0)
    model = VQVAE(config)
    gen = torch.Generator().manual_seed(0)
    pool = [torch.randn(batch, WINDOW, config.input_dim, generator=gen) for _ in range(2)]

    def loss_fn(m: nn.Module, x: torch.Tensor):
        x_rec, commit, _ = m(x)
        return vq_loss(x_rec, x, commit, 0.02, 0.5)

    return model, loss_fn, pool, 0.0


class _TextAndDenoiser(nn.Module):
    """HSA head + denoiser, as ``mdd train`` trains them."""

    def __init__(self, config: DenoiserConfig) -> None:
        super().__init__()
        self.head = HSAHead(TEXT_DIM, TEXT_LAYERS, config.condition_dim)
        self.denoiser = Denoiser(config)

    def forward(self, x_t, t, states, mask, drop):
        text = self.head(states, mask, drop=drop)
        return self.denoiser(x_t, t, text.states, text.mask)


def denoiser_case(size: str, batch: int, device: torch.device):
    if size == "paper":
        config = DenoiserConfig.paper()
    else:
        config = DenoiserConfig(num_codes=32, num_layers=2, width=32, num_heads=4, condition_dim=32, max_positions=50,
                                num_timesteps=10)  # fmt: skip
    torch.manual_seed(0)
    model = _TextAndDenoiser(config)
    schedule = MaskReplaceSchedule(ScheduleConfig(num_codes=config.num_codes, num_timesteps=config.num_timesteps))
    sampler = TimestepSampler(config.num_timesteps, count=torch.full((config.num_timesteps,), 1000))
    # ^ importance sampling on, as after the first steps of a run
    gen = torch.Generator().manual_seed(0)
    pool = []
    for _ in range(2):
        lengths = torch.randint(10, TOKENS + 1, (batch,), generator=gen)
        tokens = torch.randint(0, config.num_codes, (batch, TOKENS), generator=gen)
        tokens[torch.arange(TOKENS)[None] >= lengths[:, None]] = schedule.pad_id
        words = torch.randint(5, TEXT_TOKENS + 1, (batch,), generator=gen)
        mask = torch.arange(TEXT_TOKENS)[None] < words[:, None]
        states = torch.randn(batch, TEXT_LAYERS, TEXT_TOKENS, TEXT_DIM, generator=gen) * mask[:, None, :, None]
        drop = torch.rand(batch, generator=gen) < 0.05
        pool.append((tokens, states, mask, drop))

    def loss_fn(m: nn.Module, b):
        tokens, states, mask, drop = b
        t, pt = sampler.sample(tokens.shape[0], device=tokens.device)
        x_t = schedule.q_sample(tokens, t)
        logits = m(x_t, t, states, mask, drop)
        out = schedule.training_loss(schedule.predict_log_x0(logits), tokens, x_t, t, pt)
        return out.loss, {}

    return model, loss_fn, pool, 0.5


CASES = {"vq": vq_case, "denoiser": denoiser_case}


def step_flops(model: nn.Module, loss_fn, batch, device: torch.device, precision: str) -> int:
    """FLOPs of one forward and backward (counted once, outside the timed run)."""
    dtype = {"bf16": torch.bfloat16, "fp16": torch.float16}.get(precision)
    model.train()
    with FlopCounterMode(display=False) as counter:
        with torch.autocast(device.type, dtype=dtype or torch.float32, enabled=dtype is not None):
            loss, _ = loss_fn(model, batch)
        loss.backward()
    model.zero_grad(set_to_none=True)
    return int(counter.get_total_flops())


def gpu_busy_percent(device: torch.device) -> float | None:
    if device.type != "cuda":
        return None
    try:
        return float(torch.cuda.utilization(device))
    except Exception:  # pynvml missing or no NVML: report nothing rather than a guess
        return None


def run_case(name: str, size: str, batch: int, precision: str, args: argparse.Namespace) -> dict:
    device = torch.device(args.device)
    model, loss_fn, pool, clip = CASES[name](size, batch, device)
    model.to(device)
    if device.type == "cuda":
        pool = [tuple(x.pin_memory() for x in b) if isinstance(b, tuple) else b.pin_memory() for b in pool]
    first = tuple(x.to(device) for x in pool[0]) if isinstance(pool[0], tuple) else pool[0].to(device)
    flops = step_flops(model, loss_fn, first, device, precision)
    del first
    steps = args.steps
    config = LoopConfig(total_steps=args.warmup + steps, lr=2e-4, warmup_steps=10, milestones=(10**9,),
                        grad_clip=clip, log_every=steps if args.warmup % steps == 0 else 1, val_every=0,
                        ckpt_every=args.warmup + steps, keep_checkpoints=1, progress=False, batch_size=batch,
                        precision=precision, tf32=args.tf32, compile=args.compile)  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="train_speed_") as out:
        t0 = time.perf_counter()
        fit(model, loss_fn, lambda step: pool[step % len(pool)], config, out, info=DistInfo(device=device))
        wall = time.perf_counter() - t0
        rows = [r for r in read_metrics(Path(out) / "metrics.jsonl") if r["step"] > args.warmup]
    # the rows after the warm-up each time log_every steps: their mean rate is the steady rate
    rate = sum(r["steps_per_s"] for r in rows) / len(rows)
    params = sum(p.numel() for p in model.parameters() if p.requires_grad)
    row = {"model": name, "size": size, "params": params, "batch": batch, "precision": precision,
           "tf32": args.tf32, "compile": args.compile, "device": str(device),
           "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
           "steps_per_s": rate, "samples_per_s": rate * batch, "gflops_per_step": flops / 1e9,
           "tflops_per_s": flops * rate / 1e12, "wall_s": wall,
           "gpu_busy_percent": gpu_busy_percent(device)}  # fmt: skip
    if args.peak_tflops:
        row["utilisation"] = row["tflops_per_s"] / args.peak_tflops[precision if precision in args.peak_tflops
                                                                    else "fp32"]
    if device.type == "cuda":
        row["max_memory_gib"] = torch.cuda.max_memory_allocated(device) / 2**30
        torch.cuda.reset_peak_memory_stats(device)
    return row


def _flops_only(args: argparse.Namespace) -> int:
    device = torch.device(args.device)
    print("| model | params | batch | GFLOP per step (forward + backward) | GFLOP per sample |")
    print("| --- | --- | --- | --- | --- |")
    for name in args.models:
        for batch in args.batch:
            model, loss_fn, pool, _ = CASES[name](args.size, batch, device)
            model.to(device)
            first = tuple(x.to(device) for x in pool[0]) if isinstance(pool[0], tuple) else pool[0].to(device)
            flops = step_flops(model, loss_fn, first, device, "fp32")
            params = sum(p.numel() for p in model.parameters() if p.requires_grad)
            print(f"| {name} | {params / 1e6:.1f} M | {batch} | {flops / 1e9:.1f} | {flops / batch / 1e9:.2f} |")
    return 0


def _peaks(text: str | None) -> dict[str, float]:
    if not text:
        return {}
    out = {}
    for part in text.split(","):
        key, _, value = part.partition("=")
        out[key.strip()] = float(value)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", nargs="+", choices=tuple(CASES), default=list(CASES))
    p.add_argument("--size", choices=("paper", "tiny"), default="paper")
    p.add_argument("--batch", type=int, nargs="+", default=[256, 1024])
    p.add_argument("--precision", nargs="+", choices=("fp32", "bf16", "fp16"), default=["fp32", "bf16"])
    p.add_argument("--steps", type=int, default=20, help="timed steps per case")
    p.add_argument("--warmup", type=int, default=20, help="untimed steps first (a multiple of --steps)")
    p.add_argument("--tf32", action="store_true")
    p.add_argument("--compile", action="store_true")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--peak-tflops", type=_peaks, default={}, metavar="fp32=67,bf16=989",
                   help="the card's dense peak per precision, for the utilisation column")
    p.add_argument("--json", default=None, help="also write the rows to this JSON file")
    p.add_argument("--flops-only", action="store_true", help="count the FLOPs of one step per case, do not train")
    args = p.parse_args(argv)
    if args.steps < 1 or args.warmup < 0 or (args.warmup and args.warmup % args.steps):
        p.error("--steps must be >= 1 and --warmup a multiple of it")
    if args.flops_only:
        return _flops_only(args)
    rows = []
    print("| model | params | batch | precision | steps/s | samples/s | GFLOP/step | TFLOP/s | util | GPU busy |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name in args.models:
        for batch in args.batch:
            for precision in args.precision:
                try:
                    row = run_case(name, args.size, batch, precision, args)
                except torch.OutOfMemoryError:
                    print(f"| {name} | | {batch} | {precision} | out of memory | | | | | |", flush=True)
                    torch.cuda.empty_cache()
                    continue
                rows.append(row)
                util = f"{row['utilisation']:.0%}" if "utilisation" in row else "-"
                busy = f"{row['gpu_busy_percent']:.0f}%" if row["gpu_busy_percent"] is not None else "-"
                print(f"| {name} | {row['params'] / 1e6:.1f} M | {batch} | {precision} | {row['steps_per_s']:.2f} | "
                      f"{row['samples_per_s']:.0f} | {row['gflops_per_step']:.1f} | {row['tflops_per_s']:.2f} | "
                      f"{util} | {busy} |", flush=True)
    device_name = rows[0]["device_name"] if rows else args.device
    print(f"device: {device_name}; torch {torch.__version__}; size {args.size}; tf32 {args.tf32}; "
          f"compile {args.compile}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    return 0 if rows else 1


if __name__ == "__main__":
    sys.exit(main())
