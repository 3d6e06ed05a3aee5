"""Fault injection for every trainer: kill -9 at random moments, damaged checkpoints, a read-only folder.

    .venv/bin/python benchmarks/fault_injection.py [--trainers vq,denoiser,evaluator,captioner] [--kills 3]
                                                   [--seed 0] [--work DIR]

Each trainer (``mdd train-vq``, ``mdd train``, ``mdd train-eval``, ``mdd caption-train``) runs at a tiny
size on synthetic inputs made here, as a real ``python -m mdd_core`` process:

* reference: one uninterrupted run;
* kills: the run is sent SIGKILL at a random moment (half of them uniform over the reference's wall
  time, half the moment a checkpoint is being written), resumed with ``--resume`` and killed again,
  ``--kills`` times, then resumed to the end; its final weights must equal the reference's bit for bit;
* damaged checkpoints: a run is killed after its second checkpoint, then the newest is damaged
  (64 flipped bytes in model.safetensors; state.safetensors cut in half); ``--resume`` must exit 2 with
  one line naming the intact checkpoint, ``--resume-intact`` must finish bit for bit;
* read-only: the run folder is made read-only (chmod, or ``chattr +i`` for root); the command must
  exit 2 with one line before any training step.

Printed: a Markdown table per trainer (faults injected, runs recovered, steps trained again, results
lost) and the totals. "Steps trained again" is the work a kill cost (steps logged after the last
checkpoint); "results lost" counts runs whose final weights differ from the reference or that never
finished.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # this checkout's mdd_core, here and in the trainer processes (PYTHONPATH)
TRAINERS = ("vq", "denoiser", "evaluator", "captioner")


# -- tiny inputs ---------------------------------------------------------------------------------------


def _dataset(root: Path, captions: dict[str, str], splits: dict[str, str], frames: dict[str, int], seed: int,
             **info) -> Path:
    from mdd_core.data.humanml3d import Caption, DatasetInfo, DatasetWriter

    rng = np.random.default_rng(seed)
    writer = DatasetWriter(root, DatasetInfo(name=root.name, source="synthetic", **info), overwrite=True)
    for n, (clip, text) in enumerate(captions.items()):
        t = np.arange(frames[clip])[:, None]
        x = (0.3 * np.sin(0.05 * (n + 1) * t + rng.uniform(0, 6, size=(1, 263)))).astype(np.float32)
        x += rng.normal(0, 0.05, size=x.shape).astype(np.float32)
        x[:, -4:] = rng.integers(0, 2, size=(len(x), 4))
        writer.add(clip, x, np.zeros((len(x), 22, 3), np.float32), [Caption(text)], splits[clip])
    return writer.finish()


PHRASES = ["a person walks forward", "a person jumps up and down", "a person waves the right hand",
           "a person sits down on a chair"]


def _clips(n: int, seed: int, lo: int, hi: int) -> tuple[dict, dict, dict]:
    rng = np.random.default_rng(seed)
    ids = [f"c{k:03d}" for k in range(n)]
    captions = {c: PHRASES[k % len(PHRASES)] for k, c in enumerate(ids)}
    splits = {c: ("val" if k % 5 == 4 else "train") for k, c in enumerate(ids)}
    frames = {c: 4 * int(rng.integers(lo // 4, hi // 4)) for c in ids}
    return captions, splits, frames


def prepare_vq(work: Path) -> list[str]:
    from mdd_core.vq.model import VQVAEConfig

    data = _dataset(work / "data", *_clips(20, 0, 64, 120), seed=0)
    VQVAEConfig(input_dim=263, width=16, code_dim=8, nb_code=32, depth=1).save(work / "vq.json")
    return ["train-vq", "--data", str(data), "--config", str(work / "vq.json"), "--batch-size", "8", "--steps", "24",
            "--warmup", "4", "--milestones", "16", "--val-every", "8", "--val-clips", "4", "--ckpt-every", "4",
            "--log-every", "1"]


def prepare_denoiser(work: Path) -> list[str]:
    from mdd_core.diffusion.denoiser import DenoiserConfig
    from mdd_core.diffusion.schedule import ScheduleConfig
    from mdd_core.text.hsa import HSAConfig
    from mdd_core.vq.model import VQVAE, VQVAEConfig
    from mdd_core.vq.tokenize import TokenSplit, write_cache

    k, t = 16, 10
    torch.manual_seed(0)
    vq = VQVAE(VQVAEConfig(width=16, code_dim=8, nb_code=k, depth=1))
    vq.save_pretrained(work / "vq")
    captions, splits, frames = _clips(16, 1, 40, 80)
    data = _dataset(work / "data", captions, splits, frames, seed=1, caption_kind="curated")
    gen = torch.Generator().manual_seed(1)
    cache = {}
    for split in ("train", "val"):
        ids = [c for c in captions if splits[c] == split]
        tokens = [torch.randint(0, k, (frames[c] // 4,), generator=gen) for c in ids]
        cache[split] = TokenSplit(ids=ids, frames=torch.tensor([frames[c] for c in ids]), tokens=tokens)
    write_cache(work / "tokens", vq, cache, "data")
    DenoiserConfig(num_codes=k, num_layers=1, width=32, num_heads=4, condition_dim=32, max_positions=50,
                   num_timesteps=t).save(work / "denoiser.json")
    HSAConfig(output_dim=32).save(work / "text.json")
    ScheduleConfig(num_codes=k, num_timesteps=t, importance_min_count=1).save(work / "schedule.json")
    return ["train", "--vq", str(work / "vq"), "--source", f"data={data},tokens={work / 'tokens'}",
            "--denoiser-config", str(work / "denoiser.json"), "--text-config", str(work / "text.json"),
            "--schedule-config", str(work / "schedule.json"), "--batch-size", "8", "--lr", "3e-3", "--warmup", "2",
            "--steps", "24", "--ckpt-every", "4", "--val-every", "8", "--val-items", "4", "--log-every", "1"]


def prepare_evaluator(work: Path) -> list[str]:
    from mdd_core.data.humanml3d import HumanML3DFolder
    from mdd_core.data.pos import get_tagger
    from mdd_core.evaluation.data import MatchingSet
    from mdd_core.evaluation.evaluator import EvaluatorConfig
    from mdd_core.evaluation.words import WordVectorizer
    from mdd_core.evaluation.wordvec_build import vocabulary_words

    captions, splits, frames = _clips(40, 2, 44, 100)
    data = _dataset(work / "data", captions, splits, frames, seed=2)
    sets = [MatchingSet(HumanML3DFolder(data), s, np.zeros(263), np.ones(263), tagger=get_tagger("lexicon"))
            for s in ("train", "val")]
    words = vocabulary_words(t for s in sets for t in s.all_tokens())
    WordVectorizer(words, np.random.default_rng(1).normal(size=(len(words), 16))).save(work / "words")
    EvaluatorConfig(dim_word=16, dim_text_hidden=16, dim_motion_hidden=16, dim_coemb_hidden=16,
                    dim_movement_enc_hidden=16, dim_movement_latent=16, dim_movement_dec_hidden=16
                    ).save(work / "tiny.json")
    return ["train-eval", "--dataset", str(data), "--word-vectors", str(work / "words"), "--config",
            str(work / "tiny.json"), "--epochs-movement", "2", "--epochs-match", "4", "--batch-size", "8",
            "--batch-size-movement", "16", "--lr", "3e-3", "--seed", "3"]


def prepare_captioner(work: Path) -> list[str]:
    from PIL import Image

    captions, splits, frames = _clips(8, 3, 40, 60)
    data = _dataset(work / "data", captions, splits, frames, seed=3)
    for n, clip in enumerate(captions):
        folder = work / "frames" / clip
        folder.mkdir(parents=True)
        for k in range(4):
            img = np.full((24, 24, 3), 40, np.uint8)
            x = (3 * k * (n + 1)) % 18
            img[2 + n: 8 + n, x: x + 6] = (200, 60 + 20 * n, 255 - 25 * n)
            Image.fromarray(img).save(folder / f"frame_{k:02d}.png")
        (folder / "frames.json").write_text(json.dumps({"source_frames": list(range(4))}))
    return ["caption-train", "--frames", str(work / "frames"), "--dataset", str(data), "--num-frames", "4",
            "--image-size", "32", "--width", "32", "--layers", "1", "--steps", "16", "--batch-size", "2",
            "--lr", "3e-3", "--warmup-steps", "1", "--val-every", "4", "--ckpt-every", "2", "--seed", "1"]


PREPARE = {"vq": prepare_vq, "denoiser": prepare_denoiser, "evaluator": prepare_evaluator,
           "captioner": prepare_captioner}
# where each trainer's final weights go, and where its checkpoints are (the evaluator has two stages)
RESULT = {"vq": "model", "denoiser": "pipeline", "evaluator": "evaluator", "captioner": "captioner"}
PER_STEP_LOG = {"vq", "denoiser"}  # the others log once an epoch: steps trained again are not counted for them
CHECKPOINTS = {"vq": ["checkpoints"], "denoiser": ["checkpoints"], "evaluator": ["movement/checkpoints",
               "match/checkpoints"], "captioner": ["checkpoints"]}


# -- running and killing ---------------------------------------------------------------------------------


def _env() -> dict[str, str]:
    env = dict(os.environ, PYTHONHASHSEED="0", HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def start(args: list[str], out: Path, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "mdd_core", *args, "--out", str(out), "--device", "cpu", "--no-progress", *extra]
    return subprocess.Popen(cmd, cwd=REPO, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen, timeout: float = 600) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def _writing_checkpoint(out: Path, kind: str) -> bool:
    for sub in CHECKPOINTS[kind]:
        folder = out / sub
        if folder.is_dir() and any(p.name.startswith(".step_") and ".tmp-" in p.name for p in folder.iterdir()):
            return True
    return False


def kill_at(proc: subprocess.Popen, out: Path, kind: str, delay: float | None, deadline: float) -> bool:
    """SIGKILL after ``delay`` seconds, or (``delay`` None) the moment a checkpoint is being written.
    False when the process ended first (no fault injected)."""
    t0 = time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < deadline:
        if (delay is not None and time.monotonic() - t0 >= delay) or (delay is None and _writing_checkpoint(out, kind)):
            proc.send_signal(signal.SIGKILL)
            proc.communicate()
            return True
        time.sleep(0.002)
    if proc.poll() is None:
        proc.kill()
        proc.communicate()
        return True
    proc.communicate()
    return False


def weights(out: Path, kind: str) -> dict[str, torch.Tensor]:
    folder = out / RESULT[kind]
    tensors = {}
    for path in sorted(folder.rglob("*.safetensors")):
        for k, v in load_file(str(path)).items():
            tensors[f"{path.relative_to(folder)}:{k}"] = v
    if not tensors:
        raise FileNotFoundError(f"{folder}: no weights")
    return tensors


def identical(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return set(a) == set(b) and all(torch.equal(a[k], b[k]) for k in a)


def logged_steps(out: Path, kind: str) -> int:
    """Optimiser steps logged so far, over every stage (complete lines only)."""
    total = 0
    for sub in CHECKPOINTS[kind]:
        log = (out / sub).parent / "metrics.jsonl"
        if log.is_file():
            steps = []
            for line in log.read_text(encoding="utf-8", errors="replace").splitlines():
                try:
                    steps.append(int(json.loads(line)["step"]))
                except (ValueError, KeyError, TypeError):
                    continue
            total += max(steps, default=0)
    return total


def checkpointed_steps(out: Path, kind: str) -> int:
    from mdd_core.training.checkpoint import latest_checkpoint

    total = 0
    for sub in CHECKPOINTS[kind]:
        folder = latest_checkpoint(out / sub) if (out / sub).is_dir() else None
        total += int(folder.name.removeprefix("step_")) if folder is not None else 0
    return total


# -- the trials ------------------------------------------------------------------------------------------


@dataclass
class Tally:
    trainer: str
    faults: int = 0
    runs: int = 0
    recovered: int = 0
    redone_steps: int = 0
    lost: int = 0
    notes: list[str] = field(default_factory=list)

    def fail(self, note: str) -> None:
        self.notes.append(note)


def one_line_error(rc: int, err: str) -> bool:
    lines = [line for line in err.strip().splitlines() if line.strip()]
    return rc == 2 and len(lines) == 1 and "Traceback" not in err


RETRIES = 4  # fresh starts of a run that ended before its kill, each killed 4x sooner


def kill_trial(kind: str, args: list[str], out: Path, ref: dict, ref_seconds: float, kills: int,
               rng: random.Random, tally: Tally, first_at_write: bool = False) -> None:
    tally.runs += 1
    for k in range(kills):
        delay = None if (k + first_at_write) % 2 else rng.uniform(0.05, 1.0) * ref_seconds
        killed = False
        for _ in range(RETRIES):
            proc = start(args, out, *(["--resume"] if k else []))  # --resume on a run with no checkpoint starts it
            killed = kill_at(proc, out, kind, delay, deadline=3 * ref_seconds)
            if killed or k or delay is None:
                break  # a resumed run that finishes first simply ends the trial's kills
            # the first run was faster than the reference (a quieter machine): start it afresh, kill it sooner
            shutil.rmtree(out)
            delay /= 4
        if not killed:
            break  # it finished before the kill
        tally.faults += 1
        if kind in PER_STEP_LOG:
            tally.redone_steps += max(logged_steps(out, kind) - checkpointed_steps(out, kind), 0)
    if not (out / RESULT[kind]).is_dir():
        rc, _, err = finish(start(args, out, "--resume"))
        if rc != 0:
            tally.lost += 1
            tally.fail(f"resume after kills: exit {rc}: {err.strip().splitlines()[-1:] or ''}")
            return
    if identical(ref, weights(out, kind)):
        tally.recovered += 1
    else:
        tally.lost += 1
        tally.fail(f"{out}: weights differ from the reference after kills")


def _wait_for_checkpoints(proc: subprocess.Popen, out: Path, kind: str, n: int, deadline: float) -> bool:
    from mdd_core.training.checkpoint import checkpoint_folders

    t0 = time.monotonic()
    root = out / CHECKPOINTS[kind][0]
    while proc.poll() is None and time.monotonic() - t0 < deadline:
        folders = checkpoint_folders(root)
        pointer = root / "latest"
        if len(folders) >= n and pointer.is_file() and pointer.read_text().strip() == folders[-1].name:
            proc.send_signal(signal.SIGKILL)
            proc.communicate()
            return True
        time.sleep(0.005)
    proc.kill()
    proc.communicate()
    return False


def damage_trial(kind: str, args: list[str], out: Path, ref: dict, ref_seconds: float, how: str,
                 tally: Tally) -> None:
    from mdd_core.training.checkpoint import latest_checkpoint

    tally.runs += 1
    if not _wait_for_checkpoints(start(args, out), out, kind, 2, 3 * ref_seconds):
        tally.lost += 1
        tally.fail(f"{how}: the run ended before two checkpoints")
        return
    newest = latest_checkpoint(out / CHECKPOINTS[kind][0])
    if how == "flip":
        path = newest / "model.safetensors"
        data = bytearray(path.read_bytes())
        header = 8 + int.from_bytes(data[:8], "little")
        for i in random.Random(0).sample(range(header, len(data)), 64):
            data[i] ^= 0xFF
        path.write_bytes(bytes(data))
    else:
        path = newest / "state.safetensors"
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    tally.faults += 1
    rc, _, err = finish(start(args, out, "--resume"))
    if not (one_line_error(rc, err) and "is intact" in err and newest.name in err):
        tally.fail(f"{how}: --resume gave exit {rc}: {err.strip()[-300:]}")
    rc, _, err = finish(start(args, out, "--resume-intact"))
    if rc == 0 and identical(ref, weights(out, kind)):
        tally.recovered += 1
    else:
        tally.lost += 1
        tally.fail(f"{how}: --resume-intact gave exit {rc}: {err.strip()[-300:]}")


def read_only_trial(kind: str, args: list[str], out: Path, tally: Tally) -> None:
    out.mkdir(parents=True)
    os.chmod(out, 0o555)
    immutable = False
    if os.access(out, os.W_OK):  # root: chmod does not stop it
        chattr = shutil.which("chattr")
        immutable = chattr is not None and subprocess.run([chattr, "+i", str(out)], capture_output=True).returncode == 0
        if not immutable:
            os.chmod(out, 0o755)
            tally.fail("read-only: cannot make a folder read-only here (skipped)")
            return
    tally.faults += 1
    tally.runs += 1
    try:
        rc, _, err = finish(start(args, out))
    finally:
        if immutable:
            subprocess.run(["chattr", "-i", str(out)], check=True)
        os.chmod(out, 0o755)
    if one_line_error(rc, err) and any(s in err for s in ("not writable", "not permitted", "Permission denied")):
        tally.recovered += 1  # refused up front: nothing was trained, nothing lost
    else:
        tally.lost += 1
        tally.fail(f"read-only: exit {rc}: {err.strip()[-300:]}")


def run_trainer(kind: str, work: Path, kills: int, seed: int, trials: tuple[str, ...] = ("kill", "flip", "truncate",
                "read-only"), first_at_write: bool = False) -> Tally:
    """All ``trials`` for one trainer under ``work``; ``first_at_write``: the first kill lands in a checkpoint write."""
    rng = random.Random(f"{seed}-{kind}")
    (work / "inputs").mkdir(parents=True, exist_ok=True)
    args = PREPARE[kind](work / "inputs")
    tally = Tally(kind)
    t0 = time.monotonic()
    rc, _, err = finish(start(args, work / "reference"))
    ref_seconds = time.monotonic() - t0
    if rc != 0:
        raise RuntimeError(f"{kind}: the reference run failed: {err.strip()[-2000:]}")
    ref = weights(work / "reference", kind)
    if "kill" in trials:
        kill_trial(kind, args, work / "killed", ref, ref_seconds, kills, rng, tally, first_at_write)
    for how in ("flip", "truncate"):
        if how in trials:
            damage_trial(kind, args, work / how, ref, ref_seconds, how, tally)
    if "read-only" in trials:
        read_only_trial(kind, args, work / "read_only", tally)
    return tally


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trainers", default=",".join(TRAINERS), help=f"comma-separated subset of {TRAINERS}")
    p.add_argument("--kills", type=int, default=3, help="SIGKILLs per killed run (then a final resume)")
    p.add_argument("--seed", type=int, default=0, help="seeds the kill moments")
    p.add_argument("--work", default=None, help="scratch folder (default: a temporary one, removed)")
    args = p.parse_args()
    kinds = [k for k in args.trainers.split(",") if k]
    unknown = sorted(set(kinds) - set(TRAINERS))
    if unknown:
        p.error(f"--trainers: unknown {unknown}; choose from {TRAINERS}")
    scratch = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="mdd-faults-"))
    tallies = []
    t0 = time.monotonic()
    try:
        for kind in kinds:
            tally = run_trainer(kind, scratch / kind, args.kills, args.seed)
            tallies.append(tally)
            print(f"{kind}: {tally.faults} faults, {tally.recovered}/{tally.runs} runs recovered, "
                  f"{tally.lost} results lost", flush=True)
            for note in tally.notes:
                print(f"  {note}", flush=True)
    finally:
        if not args.work:
            shutil.rmtree(scratch, ignore_errors=True)
    print("\n| trainer | faults injected | runs recovered | steps trained again | results lost |")
    print("| --- | --- | --- | --- | --- |")
    for t in tallies:
        redone = t.redone_steps if t.trainer in PER_STEP_LOG else "n/a"
        print(f"| {t.trainer} | {t.faults} | {t.recovered}/{t.runs} | {redone} | {t.lost} |")
    total = Tally("all", sum(t.faults for t in tallies), sum(t.runs for t in tallies),
                  sum(t.recovered for t in tallies), sum(t.redone_steps for t in tallies), sum(t.lost for t in tallies))
    print(f"| all | {total.faults} | {total.recovered}/{total.runs} | {total.redone_steps} | {total.lost} |")
    print(f"\n{time.monotonic() - t0:.0f} s, kills per run {args.kills}, seed {args.seed}")


if __name__ == "__main__":
    main()
