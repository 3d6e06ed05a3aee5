"""``--select val_loss``: the captioner of the lowest validation loss so far, kept in ``OUT/best_val_loss``."""

from __future__ import annotations

import json
from pathlib import Path

from mdd_core.captioner.model import MotionCaptioner
from mdd_core.io import atomic_folder, atomic_write_text

BEST = "best_val_loss"  # OUT/best_val_loss: the captioner at the lowest validation loss so far (--select val_loss)


def best(out: Path) -> tuple[int, float]:
    """(step, validation loss) of the saved best captioner, (-1, inf) when none is saved yet."""
    path = out / BEST / "selected.json"
    if not path.is_file():
        return -1, float("inf")
    data = json.loads(path.read_text())
    return int(data["step"]), float(data["val_loss"])


def save_best(model: MotionCaptioner, out: Path, step: int, val_loss: float) -> None:
    with atomic_folder(out / BEST) as tmp:  # the weights and their step appear together, or not at all
        model.save_pretrained(tmp)
        atomic_write_text(tmp / "selected.json", json.dumps({"step": step, "val_loss": val_loss}) + "\n")
