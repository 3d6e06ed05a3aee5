"""The README's editing picture: a CMU take, and the same take with 2-5 s regenerated as "a person jumps".

    .venv/bin/python benchmarks/edit_picture.py [--out assets/previews/edit_131_01.png] [--seed 0]

Rows: the take as imported, then two samples of ``mdd edit TAKE --range 2:5 --prompt "a person jumps"``
(the default model and its sampling defaults); eight evenly spaced poses each.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mdd_core.editing import edit_motion, read_motion
from mdd_core.export.preview import save_filmstrip
from mdd_core.pipeline import MDDPipeline

TAKE = Path(__file__).resolve().parents[1] / "tests" / "data" / "mocap" / "cmu" / "bvh_max" / "131_01.bvh.xz"
PROMPT = "a person jumps"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("assets/previews/edit_131_01.png"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    joints = read_motion(TAKE)
    pipe = MDDPipeline.from_pretrained()
    pipe.set_progress_bar_config(disable=True)
    fps = pipe.fps
    out = edit_motion(pipe, joints, round(2 * fps), round(5 * fps), PROMPT, samples=2, seed=args.seed)
    rows = [joints, *out.joints]
    captions = ["CMU 131_01 as imported"] + [f"sample {i}: 2-5 s regenerated as '{PROMPT}'" for i in range(len(out))]
    print(save_filmstrip(args.out, rows, captions, frames=8, fps=fps))


if __name__ == "__main__":
    main()
