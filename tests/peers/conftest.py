"""The peers' tests reuse the synthetic token sources of ``tests/diffusion/test_train.py``."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "diffusion"))
