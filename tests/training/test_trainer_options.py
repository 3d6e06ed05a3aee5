"""Every trainer takes an options dataclass; ``from_args`` is the one way from its command's flags."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import pytest

from mdd_core import train_cmd
from mdd_core.captioner import train as caption_train
from mdd_core.evaluation import train as eval_train
from mdd_core.training.options import options_from_args
from mdd_core.vq import train as vq_train


def _parse(module, argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    module.add_arguments(p)
    return p.parse_args(argv)


def test_flag_defaults_are_the_options_defaults():
    vq = vq_train.VQTrainOptions.from_args(_parse(vq_train, ["--data", "D", "--out", "O"]))
    assert vq == vq_train.VQTrainOptions(data="D")
    mdd = train_cmd.MDDTrainOptions.from_args(_parse(train_cmd, ["--vq", "V", "--source", "S", "--out", "O"]))
    assert mdd == train_cmd.MDDTrainOptions(vq="V", sources=("S",))
    ev = eval_train.TrainEvalOptions.from_args(_parse(eval_train, ["--dataset", "D", "--out", "O"]))
    assert ev == eval_train.TrainEvalOptions(dataset=str(Path("D").resolve()))
    cap = caption_train.CaptionTrainOptions.from_args(
        _parse(caption_train, ["--frames", "F", "--dataset", "D", "--out", "O"]))
    assert cap == caption_train.CaptionTrainOptions(frames=str(Path("F").resolve()), dataset=str(Path("D").resolve()))


def test_flags_reach_the_options():
    args = _parse(train_cmd, ["--vq", "V", "--source", "A", "--source", "B", "--out", "O", "--milestones", "3", "5",
                              "--token-aug", "--precision", "bf16", "--workers", "2", "--spans", "min-length"])
    opts = train_cmd.MDDTrainOptions.from_args(args)
    assert (opts.sources, opts.milestones, opts.token_aug, opts.precision, opts.workers, opts.spans) == (
        ("A", "B"), (3, 5), True, "bf16", 2, "min-length")
    vq = vq_train.VQTrainOptions.from_args(_parse(vq_train, ["--data", "D", "--out", "O", "--milestones",
                                                             "--positions-weight", "0.25", "--tf32"]))
    assert (vq.milestones, vq.positions_weight, vq.tf32) == ((), 0.25, True)


def test_a_field_without_its_flag_is_an_error():
    @dataclasses.dataclass
    class Opts:
        steps: int = 1
        renamed: int = 2

    with pytest.raises(TypeError, match="Opts.renamed"):
        options_from_args(Opts, argparse.Namespace(steps=3))
    assert options_from_args(Opts, argparse.Namespace(steps=3), no_flag=("renamed",)) == Opts(3, 2)
