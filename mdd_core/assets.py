"""Where the project's shipped data lies: one name for each place (no torch, no bpy)."""

from __future__ import annotations

from pathlib import Path

# The embedded default model (a pipeline folder; SPEC §9).
DEFAULT_MODEL_DIR = Path(__file__).resolve().parent.parent / "assets" / "default_model"
