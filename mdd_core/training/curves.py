"""``mdd curves``: training curves of one or several runs as a PNG, from their ``metrics.jsonl``.

::

    mdd curves outputs/runs/mdd_default outputs/runs/mdd_wmc --keys loss,val_loss --out curves.png \\
        [--labels curated,"+ automatic"] [--smooth 5] [--log-y]

One panel per key, one line per run, x = training step. Rows of a run that lack a key are skipped
(validation rows come every ``val_every`` steps, training rows every ``log_every``), so train and
validation metrics plot side by side. ``--smooth N`` draws a centred moving average of N points
over the raw values (drawn faint); series of at most 15 points (validation) are drawn as they are.
Written with matplotlib's Agg backend to a temporary file, then renamed.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mdd_core.errors import DatasetError
from mdd_core.io import atomic_path
from mdd_core.training.logging import read_metrics

SPARSE_POINTS = 15  # a series with this few points is drawn raw with markers, never smoothed


def run_series(run: str | Path, key: str) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of ``key`` in a run folder's (or a ``metrics.jsonl`` file's) log; finite values only."""
    path = Path(run)
    path = path / "metrics.jsonl" if path.is_dir() else path
    if not path.is_file():
        raise DatasetError(f"{run}: no metrics.jsonl (not a training run folder)")
    steps, values = [], []
    for row in read_metrics(path):
        value = row.get(key)
        if isinstance(value, (int, float)) and math.isfinite(value) and "step" in row:
            steps.append(int(row["step"]))
            values.append(float(value))
    return np.asarray(steps), np.asarray(values)


def moving_average(values: np.ndarray, width: int) -> np.ndarray:
    """Centred moving average over ``width`` points (shorter at the ends, so no point is lost)."""
    if width <= 1 or len(values) < 2:
        return values
    half = width // 2
    csum = np.concatenate([[0.0], np.cumsum(values)])
    lo = np.clip(np.arange(len(values)) - half, 0, len(values))
    hi = np.clip(np.arange(len(values)) + half + 1, 0, len(values))
    return (csum[hi] - csum[lo]) / (hi - lo)


def plot_curves(runs: Sequence[str | Path], keys: Sequence[str], out: str | Path, *,
                labels: Sequence[str] | None = None, smooth: int = 1, log_y: bool = False,
                title: str = "") -> Path:
    """Draw ``keys`` of every run (one panel per key) into the PNG ``out``; returns its path."""
    import matplotlib

    matplotlib.use("Agg")  # no display: files only
    import matplotlib.pyplot as plt

    if not runs or not keys:
        raise ValueError("curves: give at least one run and one key")
    labels = list(labels) if labels else [Path(r).name for r in runs]
    if len(labels) != len(runs):
        raise ValueError(f"--labels: {len(labels)} labels for {len(runs)} runs")
    series = {(r, k): run_series(r, k) for r in runs for k in keys}
    for k in keys:
        if not any(len(series[(r, k)][0]) for r in runs):
            raise DatasetError(f"--keys {k}: no run logs it (runs: {', '.join(map(str, runs))})")
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.2), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, key in zip(axes[0], keys, strict=True):
        for n, (run, label) in enumerate(zip(runs, labels, strict=True)):
            steps, values = series[(run, key)]
            if not len(steps):
                continue
            colour = colours[n % len(colours)]
            sparse = len(steps) <= SPARSE_POINTS  # e.g. validation rows: drawn as they are, with markers
            if smooth > 1 and not sparse:
                ax.plot(steps, values, color=colour, alpha=0.25, linewidth=0.8)
            ax.plot(steps, values if sparse else moving_average(values, smooth), color=colour, label=label,
                    linewidth=1.5, marker="o" if sparse else None, markersize=3)
        ax.set_title(key)
        ax.set_xlabel("step")
        if log_y:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", help="training run folders (each with metrics.jsonl)")
    p.add_argument("--keys", default="loss,val_loss", help="comma list of logged metrics (default: %(default)s)")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--labels", default="", help="comma list, one per run (default: the folder names)")
    p.add_argument("--smooth", type=int, default=1, help="moving-average width in logged points (default 1: off)")
    p.add_argument("--log-y", action="store_true", help="logarithmic value axis")
    p.add_argument("--title", default="")


def run(args: argparse.Namespace) -> int:
    labels = [s.strip() for s in args.labels.split(",")] if args.labels else None
    keys = [k.strip() for k in args.keys.split(",") if k.strip()]
    out = plot_curves(args.runs, keys, args.out, labels=labels, smooth=args.smooth, log_y=args.log_y,
                      title=args.title)
    print(f"curves: wrote {out}")
    return 0


__all__ = ["run_series", "moving_average", "plot_curves", "add_arguments", "run"]
