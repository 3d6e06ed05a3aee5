"""Import every mocap file under some folders and report counts and failures.

    python -m mdd_core.mocap.check /work/shared/data/cmu /work/shared/data/bandai_namco

prints one line per failure (``<file>: <problem>``) and a summary per rig preset. Nothing is
written. ``--strict`` makes the exit status 1 when any file fails.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from mdd_core.mocap.convert import TARGET_FPS, ImportedMotion, import_folder


@dataclass
class CheckReport:
    """What :func:`check_folders` found."""

    results: list[ImportedMotion] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    seconds: float = 0.0

    def summary_lines(self) -> list[str]:
        by_rig: Counter[str] = Counter(r.rig for r in self.results)
        frames: Counter[str] = Counter()
        windows: Counter[str] = Counter()
        rates: Counter[str] = Counter()
        for r in self.results:
            frames[r.rig] += len(r.joints)
            windows[r.rig] += len(r.windows)
            rates[f"{r.source_fps:g} fps ({r.fps_source})"] += 1
        lines = [
            f"{rig}: {n} files, {frames[rig]} frames at 20 fps ({frames[rig] / TARGET_FPS / 60:.1f} min), "
            f"{windows[rig]} windows"
            for rig, n in sorted(by_rig.items())
        ]
        lines.append("frame rates: " + ", ".join(f"{k}: {v}" for k, v in sorted(rates.items())))
        short = [r.path for r in self.results if not r.windows]
        if short:
            lines.append(f"imported but too short for a window (under 40 frames at 20 fps): {len(short)} files: "
                         + ", ".join(short[:10]) + (", ..." if len(short) > 10 else ""))  # fmt: skip
        lines.append(f"imported {len(self.results)} files, failed {len(self.failures)}, in {self.seconds:.1f} s")
        return lines


def check_folders(folders: Iterable[str | Path]) -> CheckReport:
    """Import every .bvh/.amc (plain or .xz) under ``folders``; nothing is written."""
    start = time.perf_counter()
    results, failures = import_folder(list(folders))
    return CheckReport(results=results, failures=failures, seconds=time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mdd_core.mocap.check", description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path, help="folders (or files) to import")
    parser.add_argument("--strict", action="store_true", help="exit with status 1 if any file fails")
    args = parser.parse_args(argv)
    for folder in args.folders:
        if not folder.exists():
            print(f"{folder}: no such file or folder", file=sys.stderr)
            return 2
    report = check_folders(args.folders)
    for line in report.failures:
        print(f"FAIL {line}")
    for line in report.summary_lines():
        print(line)
    return 1 if args.strict and report.failures else 0


if __name__ == "__main__":
    sys.exit(main())
