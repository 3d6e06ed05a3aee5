"""Fuzz the mocap importers: mutated BVH and ASF/AMC files must import or fail with a MotionFormatError.

    python -m mdd_core.mocap.fuzz --inputs 20000 --seed 0 [--seeds tests/data/mocap]

Seeds are the BVH and ASF/AMC files under ``--seeds`` (each cut to its first 12 frames so that
an input takes milliseconds). Each input applies one to three mutations to a seed: byte flips,
truncation, deleted/duplicated/swapped lines, a number replaced by a huge, tiny, NaN or
Unicode-digit value, an absurd Frame Time or frame count, a very deep or very wide hierarchy.
Each mutated file goes through :func:`mdd_core.mocap.convert.import_file` as a user's would.

Outcomes by class: ``imported`` (finite joints), ``refused`` (a one-line MotionFormatError
naming the file), and the failures the goal is zero of: ``crash:<Type>`` (any other
exception), ``nonfinite`` (imported, but a joint is NaN or infinite), ``multiline`` or
``long`` messages (more than one line, over 500 characters). Exit status 1 if any failure.
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mdd_core.errors import MotionFormatError
from mdd_core.mocap.convert import import_file
from mdd_core.mocap.textio import format_suffix, read_text

SEED_FRAMES = 12
MAX_MESSAGE = 500
_WEIRD_NUMBERS = (
    "1e308", "-1e308", "1e300", "1e-320", "nan", "inf", "-inf", "1e9", "0", "-0", "\u00b2", "\u0661\u0662",
    "\uff13", "1_000", "0x10", "999999999999999999999999", "", "-", ".", "1e", "NaN", "1.#INF",
)  # fmt: skip


def cut_frames(text: str, kind: str, frames: int = SEED_FRAMES) -> str:
    """The first ``frames`` frames of a BVH or AMC text (the header kept, ``Frames:`` corrected)."""
    lines = text.splitlines()
    if kind == ".bvh":
        at = next((i for i, line in enumerate(lines) if line.strip().startswith("Frame Time")), None)
        if at is None:
            return text
        rows = [line for line in lines[at + 1 :] if line.strip()][:frames]
        head = [f"Frames: {len(rows)}" if line.strip().startswith("Frames") else line for line in lines[: at + 1]]
        return "\n".join(head + rows) + "\n"
    if kind == ".amc":
        out, seen = [], 0
        for line in lines:
            if line.strip().isascii() and line.strip().isdigit():
                seen += 1
                if seen > frames:
                    break
            out.append(line)
        return "\n".join(out) + "\n"
    return text


def deep_bvh(depth: int, frames: int = 3) -> str:
    """A valid BVH whose hierarchy is one chain ``depth`` joints deep."""
    root_channels = "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"
    head = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", root_channels]
    for k in range(1, depth):
        head += [f"JOINT j{k}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    head += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * depth
    channels = 6 + 3 * (depth - 1)
    rows = [" ".join(["0"] * channels)] * frames
    return "\n".join(head + ["MOTION", f"Frames: {frames}", "Frame Time: 0.0333333"] + rows) + "\n"


def _replace_number(rng: random.Random, text: str) -> str:
    tokens = text.split(" ")
    spots = [i for i, t in enumerate(tokens) if t.strip() and t.strip().lstrip("-").replace(".", "", 1).isdigit()]
    if not spots:
        return text
    for _ in range(rng.randint(1, 3)):
        i = rng.choice(spots)
        tokens[i] = tokens[i].replace(tokens[i].strip(), rng.choice(_WEIRD_NUMBERS))
    return " ".join(tokens)


def _mutate_lines(rng: random.Random, text: str) -> str:
    lines = text.splitlines()
    if not lines:
        return text
    i = rng.randrange(len(lines))
    op = rng.choice(("delete", "duplicate", "swap", "blank"))
    if op == "delete":
        del lines[i]
    elif op == "duplicate":
        lines.insert(i, lines[i])
    elif op == "swap":
        j = rng.randrange(len(lines))
        lines[i], lines[j] = lines[j], lines[i]
    else:
        lines[i] = ""
    return "\n".join(lines) + "\n"


def _flip_bytes(rng: random.Random, text: str) -> str:
    raw = bytearray(text.encode("utf-8", "surrogateescape"))
    for _ in range(rng.randint(1, 8)):
        if raw:
            raw[rng.randrange(len(raw))] = rng.randrange(256)
    return raw.decode("latin-1")


def _truncate(rng: random.Random, text: str) -> str:
    return text[: rng.randrange(len(text) + 1)]


def _header(rng: random.Random, text: str) -> str:
    """An absurd Frame Time, frame count or channel count."""
    lines = text.splitlines()
    value = rng.choice(("1e-320", "100", "1e6", "0", "-1", "nan", "\u00b2", "0.00000001", "10000000"))
    for k, line in enumerate(lines):
        s = line.strip()
        if s.startswith("Frame Time") and rng.random() < 0.5:
            lines[k] = f"Frame Time: {value}"
            break
        if s.startswith("Frames") and rng.random() < 0.5:
            lines[k] = f"Frames: {value}"
            break
        if s.startswith("CHANNELS") and rng.random() < 0.1:  # an earlier mutation may have cut its count
            parts = s.split()
            lines[k] = " ".join(["CHANNELS", value, *parts[2:]])
            break
    return "\n".join(lines) + "\n"


def _huge_token(rng: random.Random, text: str) -> str:
    lines = text.splitlines()
    i = rng.randrange(max(len(lines), 1))
    lines.insert(i, "x" * rng.choice((1000, 100_000)))
    return "\n".join(lines) + "\n"


MUTATIONS: dict[str, Callable[[random.Random, str], str]] = {
    "number": _replace_number, "lines": _mutate_lines, "bytes": _flip_bytes, "truncate": _truncate,
    "header": _header, "huge_token": _huge_token,
}  # fmt: skip


def classify(path: Path, skeleton: Path | None = None) -> str:
    """Import ``path`` and name the outcome class (see the module doc); an ASF's errors name ``skeleton``."""
    try:
        result = import_file(path, fps=None if format_suffix(path) == ".bvh" else 120.0)
    except MotionFormatError as exc:
        message = str(exc)
        if "\n" in message or "\r" in message:
            return "multiline"
        if len(message) > MAX_MESSAGE:
            return "long"
        named = message.startswith(str(path)) or (skeleton is not None and message.startswith(str(skeleton)))
        return "refused" if named else "unnamed"
    except Exception as exc:  # the fuzzer's job is to find these
        return f"crash:{type(exc).__name__}"
    return "imported" if np.isfinite(result.joints).all() else "nonfinite"


def load_seeds(folder: Path) -> list[tuple[str, str, str | None]]:
    """(kind, text, asf text or None) for every BVH and AMC under ``folder`` (AMC with the ASF beside it)."""
    seeds = []
    for path in sorted(folder.rglob("*")):
        kind = format_suffix(path)
        if kind == ".bvh":
            seeds.append((kind, cut_frames(read_text(path), kind), None))
        elif kind == ".amc":
            asf = next(path.parent.glob(path.name.split("_")[0] + ".asf*"), None)
            if asf is not None:
                seeds.append((kind, cut_frames(read_text(path), kind), read_text(asf)))
    return seeds


def run(inputs: int, seed: int, seeds_folder: Path, report: Callable[[str], None] = print) -> Counter[str]:
    """Try ``inputs`` mutated files; returns outcome counts (also by mutation, ``<class> <- <mutation>``)."""
    rng = random.Random(seed)
    seeds = load_seeds(seeds_folder)
    if not seeds:
        raise SystemExit(f"{seeds_folder}: no .bvh or .amc seed files")
    counts: Counter[str] = Counter()
    examples: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="mdd-fuzz-") as tmp:
        folder = Path(tmp)
        for n in range(inputs):
            kind, text, asf = rng.choice(seeds)
            if rng.random() < 0.02:
                kind, text, asf, names = ".bvh", deep_bvh(rng.choice((300, 1500, 5000))), None, ["deep"]
            else:
                names = rng.sample(sorted(MUTATIONS), rng.randint(1, 3))
                mutate_asf = asf is not None and rng.random() < 0.4
                for name in names:
                    if mutate_asf:
                        asf = MUTATIONS[name](rng, asf)
                    else:
                        text = MUTATIONS[name](rng, text)
            path = folder / f"{n:02d}_01{kind}"  # a CMU-like name: the AMC finds 'NN.asf' beside it
            path.write_text(text, encoding="utf-8", errors="surrogateescape")
            if asf is not None:
                (folder / f"{n:02d}.asf").write_text(asf, encoding="utf-8", errors="surrogateescape")
            outcome = classify(path, folder / f"{n:02d}.asf" if asf is not None else None)
            counts[outcome] += 1
            counts[f"{outcome} <- {'+'.join(names)}"] += 1
            if outcome not in ("imported", "refused") and outcome not in examples:
                kept = Path("outputs") / "fuzz" / f"{outcome.replace(':', '_')}{kind}"
                kept.parent.mkdir(parents=True, exist_ok=True)
                kept.write_text(text, encoding="utf-8", errors="surrogateescape")
                examples[outcome] = str(kept)
                report(f"{outcome}: kept as {kept}")
            path.unlink()
            if asf is not None:
                (folder / f"{n:02d}.asf").unlink()
    return counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mdd_core.mocap.fuzz", description=__doc__.splitlines()[0])
    parser.add_argument("--inputs", type=int, default=2000, help="mutated files to try (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    parser.add_argument("--seeds", type=Path, default=Path("tests/data/mocap"), help="folder of seed files")
    args = parser.parse_args(argv)
    if not args.seeds.is_dir():
        print(f"--seeds {args.seeds}: no such folder", file=sys.stderr)
        return 2
    start = time.perf_counter()
    counts = run(args.inputs, args.seed, args.seeds)
    classes = {k: v for k, v in counts.items() if "<-" not in k}
    print(f"{args.inputs} inputs in {time.perf_counter() - start:.0f} s: " + ", ".join(
        f"{k} {v}" for k, v in sorted(classes.items(), key=lambda kv: -kv[1])))  # fmt: skip
    bad = {k: v for k, v in classes.items() if k not in ("imported", "refused")}
    for key, value in sorted(counts.items()):
        if "<-" in key and key.split(" <- ")[0] in bad:
            print(f"  {key}: {value}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
