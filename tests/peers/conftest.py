"""The peers' tests reuse the synthetic token sources of ``tests/diffusion/test_train.py`` and the tiny
dataset and evaluator of ``tests/evaluation``."""

import sys
from pathlib import Path

for folder in ("diffusion", "evaluation"):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / folder))
