"""``mdd caption``: write several captions per rendered clip with a trained captioner (nucleus sampling).

::

    mdd caption --frames FRAMES --model runs/captioner/captioner --out captions.tsv \\
        [--per-clip 5] [--top-p 0.9] [--temperature 1.0] [--seed 0] [--clips ids.txt]

``captions.tsv``: a header ``clip_id<TAB>caption_no<TAB>caption``, then one row per caption. Each
clip draws ``per_clip`` captions at once, duplicates removed; while fewer than ``per_clip`` distinct
captions exist it draws again (up to ``max_rounds`` times), so a clip can end with fewer. Each clip
has its own random stream, seeded from ``seed`` and its id, so a clip's captions do not depend on
which other clips are captioned or in what order. Rows go to ``captions.tsv.partial`` clip by clip;
an interrupted run continues from it, and the finished file is renamed into place.
"""

from __future__ import annotations

import argparse
import os
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from mdd_core.captioner.data import load_frames_uint8, normalise, rendered_clips
from mdd_core.captioner.model import MotionCaptioner
from mdd_core.errors import DatasetError

HEADER = "clip_id\tcaption_no\tcaption\n"


def clip_seed(seed: int, clip_id: str) -> int:
    """A 63-bit seed from the run's seed and the clip id (the same on every machine)."""
    key = zlib.crc32(clip_id.encode("utf-8"))
    return int(np.random.SeedSequence([int(seed), key]).generate_state(1, np.uint64)[0] >> np.uint64(1))


def sample_captions(model: MotionCaptioner, pixel_values: torch.Tensor, per_clip: int, *, seed: int,
                    top_p: float = 0.9, temperature: float = 1.0, max_rounds: int = 3) -> list[str]:
    """Up to ``per_clip`` distinct captions of one clip ((F, 3, S, S) frames), in the order drawn."""
    if per_clip < 1 or max_rounds < 1:
        raise ValueError(f"per_clip and max_rounds must be >= 1, got {per_clip} and {max_rounds}")
    generator = torch.Generator(device=model.device).manual_seed(seed)
    out: list[str] = []
    for _ in range(max_rounds):
        drawn = model.sample(pixel_values[None], per_clip, top_p=top_p, temperature=temperature,
                             generator=generator)[0]
        for text in drawn:
            if text and text not in out:
                out.append(text)
        if len(out) >= per_clip:
            break
    return out[:per_clip]


def read_captions_tsv(path: str | os.PathLike) -> dict[str, list[str]]:
    """``captions.tsv`` -> {clip_id: [captions in caption_no order]}."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: captions file not found")
    lines = path.read_text(encoding="utf-8").splitlines()
    if not lines or lines[0].split("\t")[:3] != ["clip_id", "caption_no", "caption"]:
        raise DatasetError(f"{path}: expected the header 'clip_id<TAB>caption_no<TAB>caption'")
    rows: dict[str, list[tuple[int, str]]] = {}
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split("\t")
        if len(parts) != 3 or not parts[1].isdigit():
            raise DatasetError(f"{path}:{n}: expected clip_id, caption_no and caption separated by tabs")
        rows.setdefault(parts[0], []).append((int(parts[1]), parts[2]))
    return {c: [t for _, t in sorted(r)] for c, r in rows.items()}


def _resume_partial(partial: Path) -> dict[str, list[str]]:
    """Captions of an interrupted run; its last clip may be cut short, so it is dropped and redone."""
    from mdd_core.io import atomic_write_text

    if not partial.is_file():
        partial.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(partial, HEADER)
        return {}
    text = partial.read_text(encoding="utf-8")
    lines = text[: text.rfind("\n") + 1].splitlines(keepends=True)[1:]  # complete rows only
    last = lines[-1].split("\t")[0] if lines else None
    kept = [line for line in lines if line.split("\t")[0] != last]
    atomic_write_text(partial, HEADER + "".join(kept))
    return read_captions_tsv(partial)


def _clean(text: str) -> str:
    return " ".join(text.replace("\t", " ").split())


def caption_clips(model: MotionCaptioner, frames_root: str | os.PathLike, out: str | os.PathLike,
                  clip_ids: Sequence[str] | None = None, *, per_clip: int = 5, top_p: float = 0.9,
                  temperature: float = 1.0, seed: int = 0, max_rounds: int = 3,
                  progress: bool = True) -> dict[str, list[str]]:
    """Caption ``clip_ids`` (default: every rendered clip) into ``out`` (TSV); returns {clip: captions}."""
    from tqdm import tqdm

    c = model.config
    frames_root, out = Path(frames_root), Path(out)
    rendered = rendered_clips(frames_root, c.num_frames)
    if clip_ids is None:
        clip_ids = rendered
    else:
        missing = sorted(set(clip_ids) - set(rendered))
        if missing:
            raise DatasetError(f"{frames_root}: {len(missing)} clips are not rendered (e.g. {missing[0]})")
    partial = out.with_name(out.name + ".partial")
    done = _resume_partial(partial)
    model.eval()
    with open(partial, "a", encoding="utf-8") as fh:
        for clip_id in tqdm([i for i in clip_ids if i not in done], desc="caption", unit="clip",
                            disable=not progress):
            frames = normalise(load_frames_uint8(frames_root / clip_id, c.num_frames, c.image_size, c.crop),
                               c.image_mean, c.image_std)
            texts = sample_captions(model, frames, per_clip, seed=clip_seed(seed, clip_id), top_p=top_p,
                                    temperature=temperature, max_rounds=max_rounds)
            fh.write("".join(f"{clip_id}\t{k}\t{_clean(t)}\n" for k, t in enumerate(texts)))
            fh.flush()
            done[clip_id] = [_clean(t) for t in texts]
        os.fsync(fh.fileno())
    os.replace(partial, out)
    return {i: done[i] for i in clip_ids if i in done}


# -- command line ------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", required=True, help="rendered frames (python -m blender_addon.render)")
    p.add_argument("--model", required=True, help="a captioner folder (caption-train's OUT/captioner)")
    p.add_argument("--out", required=True, help="captions TSV to write")
    p.add_argument("--clips", default="", help="a file of clip ids, one a line (a split file); default: all")
    p.add_argument("--per-clip", type=int, default=5, help="distinct captions per clip (default 5)")
    p.add_argument("--top-p", type=float, default=0.9, help="nucleus sampling mass (default 0.9, as the authors)")
    p.add_argument("--temperature", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-rounds", type=int, default=3, help="draws per clip while captions repeat")
    p.add_argument("--device", default="cpu")
    p.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    model = MotionCaptioner.from_pretrained(args.model, device=args.device)
    clip_ids = None
    if args.clips:
        path = Path(args.clips)
        if not path.is_file():
            raise DatasetError(f"--clips {path}: file not found")
        clip_ids = [line.strip() for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
    result = caption_clips(model, args.frames, args.out, clip_ids, per_clip=args.per_clip, top_p=args.top_p,
                           temperature=args.temperature, seed=args.seed, max_rounds=args.max_rounds,
                           progress=not args.no_progress)
    total = sum(len(v) for v in result.values())
    print(f"caption: {total} captions for {len(result)} clips in {args.out}")
    return 0


__all__ = ["sample_captions", "caption_clips", "read_captions_tsv", "clip_seed", "add_arguments", "run"]
