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

``--ab REV`` compares the sampling code of this working tree with revision ``REV`` (e.g. ``HEAD``) in
one process: the shipped model, 4 samples x 196 frames with guidance at 100 and 20 steps, the two
versions alternating ``--rounds`` times (A B A B ...), median ratio new / old per step count; then
checks that both give the same tokens for several seeds and prompts. The old files
(``mdd_core/diffusion/{schedule,sampling,denoiser}.py``, ``mdd_core/pipeline.py``) are read with
``git show`` and imported under other module names; nothing in the repository changes.
``--ab REV --parts`` times each changed function instead (posterior, step, x0 log-softmax, guidance,
one denoiser forward) on inputs captured from one real generation, and checks each gives the same output.

``--matrix`` adds the latency grid of issue 9: 1, 4 and 16 samples of 196 frames at 100, 50, 20
and 10 steps for the configurations in ``--configs`` (default, paper), each as a ratio to the
100-step run of the same configuration and sample count measured in the same process; and the
FLOPs of one guided forward counted by ``torch.utils.flop_counter`` next to the analytic count.

``--peers random`` (or ``--peers AR_DIR,MASKED_DIR``: ``mdd train-peer`` pipelines) times only the peers of
issue 18 beside MDD: the whole call for 1 and 4 samples of 196 frames, each peer at its stored defaults
(AR: 49 next-token steps, unguided; masked: 10 iterations, guided), MDD at 100 steps with guidance s = 2.5,
and each peer's ratio to MDD's 100-step time for the same samples, measured in the same process. With
``random``, peers of the default size (4 x 192, the default denoiser's) with random weights.

Each line prints the time, the ratio to the paper forward measured here, GFLOP, utilisation of the
measured matmul rate, and the process's peak memory so far. Other processes on the machine slow
everything down (PERF.md); the ratios are what compare across runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import importlib.util
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mdd_core.diffusion.denoiser import Denoiser, DenoiserConfig  # noqa: E402
from mdd_core.diffusion.sampling import guide  # noqa: E402
from mdd_core.diffusion.schedule import MaskReplaceSchedule  # noqa: E402
from mdd_core.pipeline import DEFAULT_MODEL_DIR, MDDPipeline  # noqa: E402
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
                    return pipe(prompt, 196, samples=samples, scale=2.5, steps=steps, seed=0)
                seconds = timed(call, repeats, device)
                base = base or seconds
                print(f"{samples:7d} {steps:5d} {seconds:9.3f} {seconds / base:11.2f}  {peak_memory_mb(device)}")


# Files whose old versions ``--ab`` imports, under ``mdd_ab_old.<name>``, and the modules they replace.
AB_FILES = {
    "schedule": ("mdd_core/diffusion/schedule.py", "mdd_core.diffusion.schedule"),
    "denoiser": ("mdd_core/diffusion/denoiser.py", "mdd_core.diffusion.denoiser"),
    "sampling": ("mdd_core/diffusion/sampling.py", "mdd_core.diffusion.sampling"),
    "pipeline": ("mdd_core/pipeline.py", "mdd_core.pipeline"),
}
REPO = Path(__file__).resolve().parent.parent


def load_revision(rev: str) -> dict:
    """Modules of revision ``rev`` by short name (schedule, denoiser, sampling, pipeline), imported from
    ``git show`` output (read only) under ``mdd_ab_old.*``."""
    folder = Path(tempfile.mkdtemp(prefix="mdd_ab_"))
    modules = {}
    for name, (path, _) in AB_FILES.items():  # dependency order: each imports only earlier ones
        try:
            text = subprocess.run(["git", "show", f"{rev}:{path}"], cwd=REPO, check=True, capture_output=True,
                                  text=True).stdout
        except subprocess.CalledProcessError as exc:
            raise SystemExit(f"--ab {rev}: cannot read {path} at that revision: {exc.stderr.strip()}") from None
        for other, (_, other_dotted) in AB_FILES.items():
            text = text.replace(f"from {other_dotted} import", f"from mdd_ab_old.{other} import")
        file = folder / f"{name}.py"
        file.write_text(text)
        spec = importlib.util.spec_from_file_location(f"mdd_ab_old.{name}", file)
        module = importlib.util.module_from_spec(spec)
        sys.modules[f"mdd_ab_old.{name}"] = module
        spec.loader.exec_module(module)
        modules[name] = module
    return modules


def compare_revision(rev: str, rounds: int, seeds: int) -> None:
    """Time this tree against ``rev`` alternately in one process and check they draw the same tokens."""
    old_module = load_revision(rev)["pipeline"]
    new, old = MDDPipeline.from_pretrained(), old_module.MDDPipeline.from_pretrained(DEFAULT_MODEL_DIR)
    for pipe in (new, old):
        pipe.set_progress_bar_config(disable=True)
    prompt = "a person walks forward and waves with the right hand"
    print(f"\nA/B: this working tree (new) against {rev} (old), shipped model, 4 x 196 frames, guided, "
          f"{rounds} alternating rounds")
    print(f"{'steps':>5s} {'old s':>8s} {'new s':>8s} {'new / old':>9s} {'per-round ratios'}")
    for steps in (100, 20):
        def call(pipe, steps=steps):
            return pipe(prompt, 196, samples=4, scale=2.5, steps=steps, seed=0)
        call(new), call(old)  # warm-up
        times = {"old": [], "new": []}
        for r in range(rounds):
            order = (("old", old), ("new", new)) if r % 2 == 0 else (("new", new), ("old", old))
            for label, pipe in order:
                t0 = time.perf_counter()
                call(pipe)
                times[label].append(time.perf_counter() - t0)
        ratios = [n / o for n, o in zip(times["new"], times["old"], strict=True)]
        print(f"{steps:5d} {statistics.median(times['old']):8.3f} {statistics.median(times['new']):8.3f} "
              f"{statistics.median(ratios):9.3f} {' '.join(f'{x:.2f}' for x in ratios)}")
    cases = [(p, steps, seed, scale, guidance)
             for seed in range(seeds) for steps in (100, 20, 7)
             for p, scale, guidance in (("a person walks forward", 2.5, "probability"),
                                        ("someone jumps and spins", 4.0, "log"),
                                        ("a man waves", 0.0, "probability"))]
    # Two prompts of different lengths: PAD in the batch, so the self-attention mask is used too.
    cases += [(["a person walks forward", "a man waves"], steps, seed, 2.5, "probability")
              for seed in range(seeds) for steps in (100, 20)]
    same = 0
    for p, steps, seed, scale, guidance in cases:
        length = [196, 120] if isinstance(p, list) else 196 if seed % 2 == 0 else 120
        kwargs = dict(samples=3, scale=scale, steps=steps, seed=seed, guidance=guidance)
        a, b = new(p, length, **kwargs), old(p, length, **kwargs)  # positional: old revisions named it length
        equal = torch.equal(a.tokens, b.tokens)
        same += equal
        if not equal:
            print(f"  tokens differ: {p!r} {kwargs}: {(a.tokens != b.tokens).float().mean():.1%} of positions")
    print(f"same tokens in {same} of {len(cases)} generations (seeds 0..{seeds - 1}, 100/20/7 steps, "
          "probability/log/no guidance, 196/120 frames, and two prompts of 196 + 120 frames)")


def compare_parts(rev: str, repeats: int) -> None:
    """Each changed function of this tree against ``rev`` on inputs captured from one real generation
    (shipped model, 4 x 196 frames, guided, 100 steps): time per call (median), ratio, equality."""
    old_modules = load_revision(rev)
    new, old = MDDPipeline.from_pretrained(), old_modules["pipeline"].MDDPipeline.from_pretrained(DEFAULT_MODEL_DIR)
    captured: list[tuple] = []
    step = new.schedule.step

    def capture(log_p, t, x_t, **kwargs):
        out = step(log_p, t, x_t, **kwargs)
        captured.append((log_p.clone(), int(t), x_t.clone(), out.prev_timestep))
        return out

    new.schedule.step = capture
    new.set_progress_bar_config(disable=True)
    with torch.inference_mode():
        new("a person walks forward and waves with the right hand", 196, samples=4, scale=2.5, steps=100,
            seed=0)
    del new.schedule.step
    cases = captured[::20]  # t = 99, 79, ..., 19
    gen = torch.Generator().manual_seed(0)
    # Text as guided sampling sees it: 4 prompts of 13 tokens, then 4 null conditions (1 token, padded).
    mask = torch.arange(13).expand(8, 13) < torch.tensor([13] * 4 + [1] * 4)[:, None]
    cond = torch.randn(8, 13, new.denoiser.config.condition_dim, generator=gen)

    def per_call(fn) -> float:
        fn()
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return statistics.median(times) * 1e6

    rows = []
    with torch.inference_mode():
        for name, run in (
            ("q_posterior", lambda sch, lp, t, x, prev: sch.q_posterior(lp, x, t, prev)),
            ("step (posterior + Gumbel draw)",
             lambda sch, lp, t, x, prev: sch.step(lp, t, x, prev_t=prev,
                                                  generator=torch.Generator().manual_seed(t)).prev_sample),
        ):
            t_new = t_old = 0.0
            same = True
            for case in cases:
                new_call, old_call = functools.partial(run, new.schedule, *case), functools.partial(run, old.schedule,
                                                                                                   *case)
                t_new += per_call(new_call)
                t_old += per_call(old_call)
                same &= torch.equal(new_call(), old_call())
            rows.append((name, t_old / len(cases), t_new / len(cases), same))
        # x0 log-softmax and guidance on the denoiser's own output layout (a transposed (B, N, K) tensor)
        logits = torch.randn(8, 49, new.denoiser.config.num_codes, generator=gen).mul_(4).transpose(1, 2)
        rows.append(("predict_log_x0", per_call(lambda: old.schedule.predict_log_x0(logits)),
                     per_call(lambda: new.schedule.predict_log_x0(logits)),
                     torch.equal(old.schedule.predict_log_x0(logits), new.schedule.predict_log_x0(logits))))
        lp = new.schedule.predict_log_x0(logits)
        old_guide, new_guide = old_modules["sampling"].guide, guide
        rows.append(("guide (probability)", per_call(lambda: old_guide(lp[:4], lp[4:], 2.5)),
                     per_call(lambda: new_guide(lp[:4], lp[4:], 2.5)),
                     torch.equal(old_guide(lp[:4], lp[4:], 2.5), new_guide(lp[:4], lp[4:], 2.5))))
        x = torch.cat([cases[2][2], cases[2][2]])
        t = torch.full((8,), cases[2][1])
        new_text = new.denoiser.precompute_text(cond, mask)
        old_cache = old.denoiser.precompute_text(cond, mask)
        rows.append(("denoiser forward (batch 8 x 49, padded text)",
                     per_call(lambda: old.denoiser(x, t, text=old_cache)),
                     per_call(lambda: new.denoiser(x, t, text=new_text)),
                     torch.equal(old.denoiser(x, t, text=old_cache), new.denoiser(x, t, text=new_text))))
    print(f"\nA/B per function: this tree against {rev}, inputs from one real generation, median of {repeats}")
    print(f"{'function':46s} {'old us':>9s} {'new us':>9s} {'new / old':>9s}  same output")
    for name, t_old, t_new, same in rows:
        print(f"{name:46s} {t_old:9.0f} {t_new:9.0f} {t_new / t_old:9.2f}  {'yes' if same else 'NO'}")


def random_peers(device: torch.device) -> list[tuple[str, object]]:
    """An AR and a masked peer of the default size with random weights (compute does not depend on training)."""
    from mdd_core.peers.ar import ARConfig, ARTransformer
    from mdd_core.peers.masked import MaskedConfig, MaskedTransformer
    from mdd_core.peers.pipeline import PeerPipeline

    torch.manual_seed(0)
    vq, text = VQVAE(VQVAEConfig.default()), HSATextEncoder(HSAConfig.default())
    ar = PeerPipeline(vq, text, ARTransformer(ARConfig())).to(device)
    masked = PeerPipeline(vq, text, MaskedTransformer(MaskedConfig())).to(device)
    return [("AR peer (random, default size)", ar), ("masked peer (random, default size)", masked)]


def peer_latency(spec: str, device: torch.device, repeats: int, sample_counts=(1, 4)) -> None:
    """Seconds per call of each peer and of MDD at 100 steps (196 frames), and the peer / MDD ratio."""
    from mdd_core.peers.pipeline import PeerPipeline

    if spec == "random":
        peers = random_peers(device)
    else:
        peers = [(f"{PeerPipeline.from_pretrained(p).kind} peer [{p}]", PeerPipeline.from_pretrained(p, device=device))
                 for p in (x.strip() for x in spec.split(",")) if p]
    mdd = default_pipeline(device)
    prompt = "a person walks forward and waves with the right hand"
    weights = "random weights" if spec == "random" else "trained weights"
    print(f"\npeers beside MDD (the default model's size, {weights}), 196 frames, median of {repeats}")
    print(f"{'pipeline':58s} {'samples':>7s} {'seconds':>9s} {'x MDD 100':>9s}  peak memory")
    with torch.inference_mode():
        for samples in sample_counts:
            base = timed(lambda samples=samples: mdd(prompt, 196, samples=samples, scale=2.5, steps=100, seed=0),
                         repeats, device)
            print(f"{'MDD, 100 steps, guided (s = 2.5)':58s} {samples:7d} {base:9.3f} {1.0:9.2f}  "
                  f"{peak_memory_mb(device)}")
            for label, pipe in peers:
                sampling = pipe.sampling
                what = (f"{sampling['steps']} iterations, s = {sampling['scale']:g}" if pipe.kind == "masked"
                        else f"49 steps, s = {sampling['scale']:g}")
                seconds = timed(lambda pipe=pipe, samples=samples: pipe(prompt, 196, samples=samples, seed=0),
                                repeats, device)
                print(f"{label + ', ' + what:58s} {samples:7d} {seconds:9.3f} {seconds / base:9.2f}  "
                      f"{peak_memory_mb(device)}")


def momask_shaped(device: torch.device):
    """MoMask's generation compute at its published size (PERF.md), random weights: a masked transformer of
    8 layers x 384 (6 heads, ff 1152 ~ its 1024) decoding 49 tokens in 10 guided iterations, its residual
    transformer (the same shape) once per residual layer (5, guided), and a VQ decoder of width 512."""
    from mdd_core.peers.masked import MaskedConfig, MaskedTransformer

    torch.manual_seed(0)
    cfg = MaskedConfig(num_layers=8, width=384, num_heads=6, mlp_ratio=3, condition_dim=192)
    base, residual = MaskedTransformer(cfg).to(device).eval(), MaskedTransformer(cfg).to(device).eval()
    text = HSATextEncoder(HSAConfig.default()).to(device).eval()
    decoder = VQVAE(dataclasses.replace(VQVAEConfig.default(), width=512)).to(device).eval()

    def generate(prompt: str, samples: int) -> torch.Tensor:
        enc = text([prompt] * samples)
        null = text.null(samples, enc.states.shape[1])
        gen = torch.Generator(device="cpu").manual_seed(0)
        ids = base.generate(enc.states, enc.mask, [49] * samples, generator=gen, iterations=10,
                            null=(null.states, null.mask), scale=3.0)
        cache = residual.precompute_text(torch.cat([enc.states, null.states]), torch.cat([enc.mask, null.mask]))
        for _ in range(5):  # one guided forward per residual layer
            residual(torch.cat([ids, ids]), cache).argmax(-1)
        return decoder.decode(ids)

    return generate


def momask_comparison(device: torch.device, repeats: int, sample_counts=(1, 4)) -> None:
    """Seconds per motion of the MoMask-shaped compute and of the default MDD model at 100/50/20/10 steps,
    in one process, and MDD's speed-up over it (PERF.md's target: >= 5x at the shipped step count)."""
    mdd = default_pipeline(device)
    momask = momask_shaped(device)
    prompt = "a person walks forward and waves with the right hand"
    print(f"\nMoMask-shaped compute (random weights) beside the default MDD model, 196 frames, median of {repeats}")
    print(f"{'pipeline':44s} {'samples':>7s} {'s / motion':>10s} {'MoMask / it':>11s}")
    with torch.inference_mode():
        for samples in sample_counts:
            base = timed(lambda samples=samples: momask(prompt, samples), repeats, device) / samples
            print(f"{'MoMask-shaped (10 iterations + 5 residual)':44s} {samples:7d} {base:10.3f} {1.0:11.2f}")
            for steps in (100, 50, 20, 10):
                seconds = timed(lambda samples=samples, steps=steps: mdd(prompt, 196, samples=samples, steps=steps,
                                                                          seed=0), repeats, device) / samples
                print(f"{f'MDD default, {steps} steps, guided':44s} {samples:7d} {seconds:10.3f} "
                      f"{base / seconds:11.2f}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--device", default="cpu")
    p.add_argument("--skip-paper", action="store_true", help="leave out the 197 M-parameter paper forward")
    p.add_argument("--matrix", action="store_true", help="also the 1/4/16 samples x 100/50/20/10 steps grid")
    p.add_argument("--configs", default="default", help="configurations of the grid: default, paper (comma list)")
    p.add_argument("--samples", default="1,4,16", help="sample counts of the grid (default: 1,4,16)")
    p.add_argument("--ab", metavar="REV", help="only compare this tree's sampling code with git revision REV")
    p.add_argument("--rounds", type=int, default=5, help="alternating A/B rounds of --ab")
    p.add_argument("--parts", action="store_true", help="with --ab: time each changed function instead")
    p.add_argument("--seeds", type=int, default=3, help="seeds whose tokens --ab compares")
    p.add_argument("--peers", metavar="random|AR_DIR,MASKED_DIR",
                   help="only time the peers (issue 18) beside MDD's 100 steps: random default-size ones or folders")
    p.add_argument("--momask", action="store_true",
                   help="only time MoMask's compute at its published size beside the default model's step counts")
    args = p.parse_args(argv)
    device = torch.device(args.device)
    torch.set_num_threads(args.threads)
    if args.momask:
        momask_comparison(device, args.repeats)
        return 0
    if args.peers:
        peer_latency(args.peers, device, args.repeats)
        return 0
    if args.ab and args.parts:
        compare_parts(args.ab, max(args.repeats, 20))
        return 0
    if args.ab:
        compare_revision(args.ab, args.rounds, args.seeds)
        return 0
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
                return pipe("a person walks forward and waves with the right hand", 196, samples=4,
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
