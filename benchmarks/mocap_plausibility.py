"""How far real takes go on the checks of ``mdd_core.mocap.convert.check_positions``.

    .venv/bin/python benchmarks/mocap_plausibility.py ../shared/data/cmu ../shared/data/bandai_namco

For every .bvh/.amc file (plain or .xz) under the folders: the largest distance of any point
from the root point over all frames, and the fastest root speed (m/s at the source rate).
Prints the largest of each with its file, and the check's limits, so that the limits can be
seen to leave real takes alone.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mdd_core.errors import MotionFormatError  # noqa: E402
from mdd_core.mocap import convert  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path)
    args = parser.parse_args(argv)
    limits = (convert.MAX_REACH_M, convert.MAX_ROOT_SPEED_M_S)
    convert.MAX_REACH_M = convert.MAX_ROOT_SPEED_M_S = float("inf")  # measure, do not refuse
    reach, speed, failed = [], [], 0
    for path in convert.expand_paths(args.folders):
        try:
            motion = convert.load_motion(path)
        except MotionFormatError:
            failed += 1
            continue
        p = motion.positions
        reach.append((float(np.linalg.norm(p - p[:, :1], axis=2).max()), path))
        if len(p) > 1:
            speed.append((float(np.linalg.norm(np.diff(p[:, 0], axis=0), axis=1).max() * motion.fps), path))
    reach.sort()
    speed.sort()
    print(f"{len(reach)} files ({failed} failed to load)")
    print(f"reach from the root: median {reach[len(reach) // 2][0]:.2f} m, max {reach[-1][0]:.2f} m ({reach[-1][1]})")
    print(f"root speed: median {speed[len(speed) // 2][0]:.2f} m/s, max {speed[-1][0]:.2f} m/s ({speed[-1][1]})")
    print(f"limits: reach {limits[0]:g} m, root speed {limits[1]:g} m/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
