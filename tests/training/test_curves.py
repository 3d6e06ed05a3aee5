"""mdd curves: metrics.jsonl of runs -> one PNG, a panel per key."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from mdd_core.cli import main
from mdd_core.errors import DatasetError
from mdd_core.training.curves import moving_average, plot_curves, run_series


def _run(folder, rows):
    folder.mkdir(parents=True)
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return folder


def test_series_skip_rows_without_the_key_and_non_finite_values(tmp_path):
    run = _run(tmp_path / "a", [{"step": 50, "loss": 2.0}, {"step": 100, "val_loss": 1.5},
                                {"step": 100, "loss": "nan"}, {"step": 150, "loss": 1.0}])
    steps, values = run_series(run, "loss")
    assert steps.tolist() == [50, 150] and values.tolist() == [2.0, 1.0]
    assert run_series(run / "metrics.jsonl", "val_loss")[1].tolist() == [1.5]


def test_moving_average_is_centred_and_keeps_every_point():
    np.testing.assert_allclose(moving_average(np.array([0.0, 3.0, 6.0, 9.0]), 3), [1.5, 3.0, 6.0, 7.5])
    np.testing.assert_allclose(moving_average(np.array([1.0, 2.0]), 1), [1.0, 2.0])


def test_plot_writes_one_png_with_a_panel_per_key(tmp_path):
    a = _run(tmp_path / "a", [{"step": s, "loss": 3 / s, "val_loss": 2 / s} for s in range(10, 200, 10)])
    b = _run(tmp_path / "b", [{"step": s, "loss": 2 / s} for s in range(10, 200, 10)])
    out = plot_curves([a, b], ["loss", "val_loss"], tmp_path / "fig" / "curves.png", labels=["A", "B"], smooth=3)
    with Image.open(out) as im:
        wide = im.size
    one = plot_curves([a], ["loss"], tmp_path / "one.png")
    with Image.open(one) as im:
        assert wide[0] > 1.8 * im.size[0] and wide[1] == im.size[1]  # two panels side by side
    assert not list((tmp_path / "fig").glob(".*"))  # no temporary file left


def test_errors_name_the_run_or_the_key(tmp_path, capsys):
    a = _run(tmp_path / "a", [{"step": 1, "loss": 1.0}])
    with pytest.raises(DatasetError, match="no run logs it"):
        plot_curves([a], ["val_loss"], tmp_path / "x.png")
    with pytest.raises(ValueError, match="2 labels for 1 runs"):
        plot_curves([a], ["loss"], tmp_path / "x.png", labels=["p", "q"])
    assert main(["curves", str(tmp_path / "missing"), "--out", str(tmp_path / "x.png")]) == 2
    assert "missing: no metrics.jsonl" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
