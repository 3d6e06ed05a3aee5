"""How far real takes go on the checks of ``mdd_core.mocap.convert.check_positions``.

    .venv/bin/python benchmarks/mocap_plausibility.py ../shared/data/cmu ../shared/data/bandai_namco

For every .bvh/.amc file (plain or .xz) under the folders, on its SMPL-22 joints at the source
rate: the largest distance of a joint from the pelvis over all frames, the fastest pelvis speed
and the 99th percentile of the pelvis speed (m/s).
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
    limits = (convert.MAX_REACH_M, convert.MAX_PELVIS_SPEED_M_S)
    convert.MAX_REACH_M = convert.MAX_PELVIS_SPEED_M_S = float("inf")  # measure, do not refuse
    reach, speed, p99, failed = [], [], [], 0
    for path in convert.expand_paths(args.folders):
        try:
            motion = convert.load_motion(path)
        except MotionFormatError:
            failed += 1
            continue
        p = convert.to_smpl22(motion)
        reach.append((float(np.linalg.norm(p - p[:, :1], axis=2).max()), path))
        if len(p) > 1:
            v = np.linalg.norm(np.diff(p[:, 0], axis=0), axis=1) * motion.fps
            speed.append((float(v.max()), path))
            p99.append((float(np.percentile(v, 99)), path))
    reach.sort()
    speed.sort()
    p99.sort()
    print(f"{len(reach)} files ({failed} failed to load)")
    print(f"reach from the pelvis: median {reach[len(reach) // 2][0]:.2f} m, max {reach[-1][0]:.2f} m ({reach[-1][1]})")
    print(f"fastest pelvis: median {speed[len(speed) // 2][0]:.2f} m/s, max {speed[-1][0]:.2f} m/s ({speed[-1][1]})")
    print(f"pelvis speed, 99th percentile: median {p99[len(p99) // 2][0]:.2f} m/s, max {p99[-1][0]:.2f} m/s "
          f"({p99[-1][1]})")
    print(f"limits: reach {limits[0]:g} m, 99th percentile of the pelvis speed {limits[1]:g} m/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
