"""Where generation time goes: the default pipeline under ``torch.profiler``, grouped by stage.

    .venv/bin/python benchmarks/profile_generation.py                 # shipped model, 4 x 196 frames, 100 steps
    .venv/bin/python benchmarks/profile_generation.py --steps 20 --threads 2 --top 25

The pipeline's own code is left untouched: stages are marked from outside, by forward hooks on
the denoiser's submodules and by wrapping the functions the sampling loop calls, each inside a
``record_function`` scope. Every op's self time goes to the innermost stage around it; a stage's
"python" column is its wall time not covered by any op or inner stage (interpreter, argument
checks, dispatcher overhead between ops). Shares are of the profiled call's wall time, which the
profiler itself inflates (it costs a few microseconds per op); the un-profiled time of the same
call, measured in the same process, is printed next to it so the inflation is visible.

Stages: text encoding (backbone + HSA, the null condition), text keys/values (cross-attention
K/V, once per call), denoiser forward (embeddings and checks, AdaLN, self-attention, cross-attention,
MLP, residuals, head), x0 log-softmax, guidance combine, scheduler posterior, Gumbel draw, loop
(token concatenation, fixed tokens, callback), VQ decode, joints (NumPy, outside torch ops).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import os
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile, record_function

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import mdd_core.diffusion.denoiser as denoiser_module  # noqa: E402
import mdd_core.diffusion.sampling as sampling_module  # noqa: E402
import mdd_core.diffusion.schedule as schedule_module  # noqa: E402
import mdd_core.pipeline as pipeline_module  # noqa: E402
from mdd_core.pipeline import MDDPipeline  # noqa: E402

PROMPT = "a person walks forward and waves with the right hand"
PREFIX = "stage:"  # record_function names this script adds start with it
TOTAL = PREFIX + "generation"

# (stage label, printed name, group), in the order the table lists them.
STAGES: list[tuple[str, str, str]] = [
    ("text", "text encoder (backbone + HSA)", "text"),
    ("null", "null condition", "text"),
    ("text_kv", "text keys/values (once per call)", "text"),
    ("den_embed", "embeddings + input checks", "denoiser forward"),
    ("den_adaln", "AdaLN (timestep MLP + norm)", "denoiser forward"),
    ("den_self", "self-attention", "denoiser forward"),
    ("den_cross", "cross-attention", "denoiser forward"),
    ("den_mlp", "MLP (LayerNorm, Linear, GELU2, Linear)", "denoiser forward"),
    ("den_block", "residual adds", "denoiser forward"),
    ("den_head", "head (LayerNorm + Linear)", "denoiser forward"),
    ("log_x0", "x0 log-softmax (predict_log_x0)", "x0, guidance, posterior, draw"),
    ("guide", "guidance combine", "x0, guidance, posterior, draw"),
    ("posterior", "scheduler posterior (q_posterior)", "x0, guidance, posterior, draw"),
    ("step", "scheduler step (mask row, PAD, rest)", "x0, guidance, posterior, draw"),
    ("gumbel", "Gumbel-max draw", "x0, guidance, posterior, draw"),
    ("loop", "sampling loop (concat, fixed tokens, callback)", "loop and call"),
    ("call", "pipeline call (checks, tokenizer, copies)", "loop and call"),
    ("vq", "VQ decode + de-normalise", "decode"),
    ("joints", "features -> joints (NumPy)", "decode"),
]


@contextlib.contextmanager
def _patched(owner: object, name: str, wrapper: Callable) -> Iterator[None]:
    own = name in vars(owner)  # an instance's bound method lives on its class: delete, do not restore
    original = getattr(owner, name)
    setattr(owner, name, wrapper(original))
    try:
        yield
    finally:
        if own:
            setattr(owner, name, original)
        else:
            delattr(owner, name)


def _scoped(label: str) -> Callable[[Callable], Callable]:
    def wrap(fn: Callable) -> Callable:
        def inner(*args, **kwargs):
            with record_function(PREFIX + label):
                return fn(*args, **kwargs)
        return inner
    return wrap


def _hook_module(module: torch.nn.Module, label: str, handles: list) -> None:
    """Open a record_function scope around ``module``'s forward (pre-hook enters, hook exits)."""
    scopes: list = []

    def pre(_module, _inputs):
        scope = record_function(PREFIX + label)
        scope.__enter__()
        scopes.append(scope)

    def post(_module, _inputs, _output):
        scopes.pop().__exit__(None, None, None)

    handles.append(module.register_forward_pre_hook(pre))
    handles.append(module.register_forward_hook(post))


CURRENT_MODULES = {"denoiser": denoiser_module, "sampling": sampling_module, "schedule": schedule_module,
                   "pipeline": pipeline_module}


@contextlib.contextmanager
def instrumented(pipe: MDDPipeline, modules: dict | None = None) -> Iterator[None]:
    """Stage scopes on ``pipe`` for the duration (hooks removed, functions restored afterwards).
    ``modules``: the denoiser/sampling/schedule/pipeline modules ``pipe`` was built from (default: this tree's)."""
    modules = CURRENT_MODULES if modules is None else modules
    handles: list = []
    den = pipe.denoiser
    _hook_module(den, "den_embed", handles)
    for block in den.blocks:
        _hook_module(block, "den_block", handles)
        _hook_module(block.norm_self, "den_adaln", handles)
        _hook_module(block.norm_cross, "den_adaln", handles)
        _hook_module(block.self_attention, "den_self", handles)
        _hook_module(block.cross_attention, "den_cross", handles)
        for m in (block.norm_mlp, block.mlp_in, block.mlp_out):
            _hook_module(m, "den_mlp", handles)
    _hook_module(den.head_norm, "den_head", handles)
    _hook_module(den.head, "den_head", handles)
    _hook_module(pipe.text_encoder, "text", handles)
    schedule = pipe.schedule
    with contextlib.ExitStack() as stack:
        for name in ("gelu2", "_gelu2_"):  # the in-place variant exists in newer revisions only
            if hasattr(modules["denoiser"], name):
                stack.enter_context(_patched(modules["denoiser"], name, _scoped("den_mlp")))
        stack.enter_context(_patched(den, "precompute_text", _scoped("text_kv")))
        stack.enter_context(_patched(pipe.text_encoder, "null", _scoped("null")))
        stack.enter_context(_patched(schedule, "predict_log_x0", _scoped("log_x0")))
        stack.enter_context(_patched(modules["sampling"], "guide", _scoped("guide")))
        stack.enter_context(_patched(schedule, "step", _scoped("step")))
        stack.enter_context(_patched(schedule, "q_posterior", _scoped("posterior")))
        stack.enter_context(_patched(modules["schedule"], "gumbel_max", _scoped("gumbel")))
        stack.enter_context(_patched(modules["pipeline"], "sample_tokens", _scoped("loop")))
        stack.enter_context(_patched(pipe, "_decode", _scoped("vq")))
        stack.enter_context(_patched(modules["pipeline"], "features_to_joints", _scoped("joints")))
        try:
            yield
        finally:
            for h in handles:
                h.remove()


def _stage_of(event) -> str:
    """The innermost stage scope around ``event`` ("call" for the outer scope itself)."""
    e = event
    while e is not None:
        if e.name.startswith(PREFIX):
            return "call" if e.name == TOTAL else e.name[len(PREFIX):]
        e = e.cpu_parent
    return "outside"


def stage_table(events) -> tuple[dict[str, float], dict[str, float], float, collections.Counter, dict, dict]:
    """Per stage: op time (top-level ops' totals), uncovered wall time ("python"), op counts; the
    call's wall time; self time and calls per op name, overall and per stage. Times in microseconds."""
    ops: dict[str, float] = collections.defaultdict(float)
    python: dict[str, float] = collections.defaultdict(float)
    counts: collections.Counter = collections.Counter()
    top: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0])
    per_stage: dict[str, dict[str, list[float]]] = collections.defaultdict(lambda: collections.defaultdict(
        lambda: [0.0, 0]))
    total = 0.0
    for e in events:
        if e.name.startswith(PREFIX):
            if e.name == TOTAL:
                total += e.cpu_time_total
            python[_stage_of(e)] += e.cpu_time_total - sum(c.cpu_time_total for c in e.cpu_children)
            continue
        stage = _stage_of(e)
        for table in (top, per_stage[stage]):
            table[e.name][0] += e.self_cpu_time_total
            table[e.name][1] += 1
        if e.cpu_parent is None or e.cpu_parent.name.startswith(PREFIX):  # a top-level op of its stage
            ops[stage] += e.cpu_time_total
            counts[stage] += 1
    return ops, python, total, counts, top, per_stage


def wall_time(pipe: MDDPipeline, steps: int, repeats: int) -> float:
    def call():
        return pipe(PROMPT, 196, samples=4, scale=2.5, steps=steps, seed=0)
    call()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--threads", type=int, default=1, help="1 is the least noisy on a shared machine")
    p.add_argument("--repeats", type=int, default=3, help="un-profiled calls timed for the comparison")
    p.add_argument("--top", type=int, default=20, help="how many ops to list")
    p.add_argument("--stage-ops", type=int, default=0, metavar="N", help="also the N slowest ops of each stage")
    p.add_argument("--rev", help="profile the sampling code of git revision REV instead of this tree "
                                 "(generation.py --ab's loader; the shipped model either way)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    modules = None
    if args.rev:
        from generation import load_revision

        modules = load_revision(args.rev)
        pipe = modules["pipeline"].MDDPipeline.from_pretrained(pipeline_module.DEFAULT_MODEL_DIR)
    else:
        pipe = MDDPipeline.from_pretrained()
    pipe.set_progress_bar_config(disable=True)
    load = os.getloadavg()[0]
    plain = wall_time(pipe, args.steps, args.repeats)

    with instrumented(pipe, modules):
        pipe(PROMPT, 196, samples=4, scale=2.5, steps=args.steps, seed=0)  # warm-up under the hooks
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            with record_function(TOTAL):
                pipe(PROMPT, 196, samples=4, scale=2.5, steps=args.steps, seed=0)
    ops, python, total, counts, top, per_stage = stage_table(prof.events())

    code = f"revision {args.rev}" if args.rev else "this working tree"
    print(f"profile ({code}): default pipeline, 4 samples x 196 frames, guided (scale 2.5), {args.steps} steps; "
          f"CPU, {args.threads} thread(s), torch {torch.__version__}, load average {load:.2f}")
    print(f"un-profiled call: {plain:.3f} s (median of {args.repeats}); profiled call: {total / 1e6:.3f} s "
          f"({total / 1e6 / plain:.2f}x: the profiler's and the stage hooks' own cost)")
    print("\nms/step and ops/step spread one-off stages (text, decode) over the steps too")
    print(f"{'stage':48s} {'share':>6s} {'ops':>6s} {'python':>6s} {'ms/call':>8s} {'ms/step':>8s} {'ops/step':>8s}")
    group_share: dict[str, float] = collections.defaultdict(float)
    listed = 0.0
    for label, name, group in STAGES:
        t_ops, t_py = ops.get(label, 0.0), python.get(label, 0.0)
        share = (t_ops + t_py) / total
        group_share[group] += share
        listed += t_ops + t_py
        print(f"{name:48s} {share:6.1%} {t_ops / total:6.1%} {t_py / total:6.1%} {(t_ops + t_py) / 1e3:8.1f} "
              f"{(t_ops + t_py) / 1e3 / args.steps:8.3f} {counts.get(label, 0) / args.steps:8.1f}")
    print(f"{'(not attributed)':48s} {(total - listed) / total:6.1%}")
    print("\nby group: " + ", ".join(f"{g} {share:.1%}" for g, share in group_share.items()))
    all_ops = sum(ops.values())
    print(f"inside ops {all_ops / total:.1%} of the call, between ops (python, checks, hooks) "
          f"{1 - all_ops / total:.1%}; {sum(counts.values())} top-level op calls, "
          f"{sum(counts.values()) / args.steps:.0f} per step")

    def op_rows(table: dict[str, list[float]], n: int, indent: str = "") -> None:
        for name, (t, calls) in sorted(table.items(), key=lambda kv: -kv[1][0])[:n]:
            print(f"{indent}{name:44s} {t / total:6.1%} {calls / args.steps:7.1f} {t / calls:8.1f}")

    print(f"\ntop {args.top} ops by self time:")
    print(f"{'op':44s} {'share':>6s} {'/step':>7s} {'us/call':>8s}")
    op_rows(top, args.top)
    if args.stage_ops:
        for label, name, _ in STAGES:
            if per_stage.get(label):
                print(f"\n{name}:")
                op_rows(per_stage[label], args.stage_ops, "  ")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
