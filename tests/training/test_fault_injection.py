"""kill -9 at random moments of every trainer, then resume bit for bit (benchmarks/fault_injection.py, one
fault each; the benchmark itself runs more and a read-only folder)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import fault_injection  # noqa: E402

CASES = [  # trainer, trials, first kill in a checkpoint write
    ("vq", ("kill", "flip"), False),
    ("denoiser", ("kill",), True),
    ("evaluator", ("kill",), False),
    ("captioner", ("kill", "truncate"), True),
]


@pytest.mark.slow
@pytest.mark.parametrize(("kind", "trials", "at_write"), CASES, ids=[c[0] for c in CASES])
def test_trainer_survives_kill_9_and_damaged_checkpoints(tmp_path, kind, trials, at_write):
    tally = fault_injection.run_trainer(kind, tmp_path, kills=1, seed=0, trials=trials, first_at_write=at_write)
    assert tally.notes == []
    assert tally.faults == len(trials) and tally.recovered == tally.runs == len(trials) and tally.lost == 0
