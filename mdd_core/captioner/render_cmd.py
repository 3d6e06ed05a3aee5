"""``mdd render``: render a dataset's clips to PNG frames by running ``python -m blender_addon.render``.

Rendering needs Blender's ``bpy`` module (and libEGL); it runs in a child process of the same Python
so that a Blender abort cannot take the ``mdd`` process with it, and ``mdd_core`` stays free of bpy.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from collections.abc import Sequence

from mdd_core.errors import MDDError


def render_command(source: str, out: str, *, frames: int = 8, size: int = 224, split: str = "all",
                   limit: int | None = None, clips: str | None = None, progress: bool = True) -> list[str]:
    cmd = [sys.executable, "-m", "blender_addon.render", source, "--out", out, "--frames", str(frames),
           "--size", str(size), "--split", split]
    if limit is not None:
        cmd += ["--limit", str(limit)]
    if clips:
        cmd += ["--clips", clips]
    if not progress:
        cmd.append("--no-progress")
    return cmd


def run_render(cmd: Sequence[str]) -> int:
    """Run the renderer; its own one-line errors reach stderr unchanged. Returns its exit status."""
    try:
        return subprocess.run(list(cmd), check=False).returncode
    except OSError as exc:
        raise MDDError(f"cannot start the renderer {cmd[0]} ({exc})") from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", help="a dataset folder in HumanML3D layout, or one (T, 22, 3) joints .npy file")
    p.add_argument("--out", required=True, help="frames folder (one subfolder per clip)")
    p.add_argument("--frames", type=int, default=8, help="PNGs per clip, sampled evenly (default 8)")
    p.add_argument("--size", type=int, default=224, help="square frame size in pixels (default 224)")
    p.add_argument("--split", default="all", help="train, val, test or all (default)")
    p.add_argument("--limit", type=int, default=None, help="render only the first N clips")
    p.add_argument("--clips", default=None, help="a file of clip ids, one a line: render only those")
    p.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    return run_render(render_command(args.source, args.out, frames=args.frames, size=args.size, split=args.split,
                                     limit=args.limit, clips=args.clips, progress=not args.no_progress))
