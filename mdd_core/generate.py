"""``mdd generate``: text to motion with a pipeline folder (default: the embedded model in ``assets/``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from mdd_core.errors import CheckpointError

DEFAULT_MODEL = Path(__file__).resolve().parent.parent / "assets" / "default_model"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--prompt", required=True, help="what the person does, in English")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="pipeline folder (default: %(default)s)")
    parser.add_argument("--length", type=float, default=6.0, help="seconds, 2.0..9.8 (default: %(default)s)")
    parser.add_argument("--samples", type=int, default=1, help="number of samples (default: %(default)s)")
    parser.add_argument("--scale", type=float, default=2.5, help="guidance scale s of eq. 8 (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=100, help="sampling steps (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    parser.add_argument("--out", type=Path, default=Path("outputs/generate"), help="output folder")


def run(args: argparse.Namespace) -> int:
    index = Path(args.model) / "model_index.json"
    if not index.is_file():
        if Path(args.model).resolve() == DEFAULT_MODEL.resolve():
            raise CheckpointError(
                f"{index}: the embedded default model has not been trained yet, so there is nothing to "
                "generate with (the tokenizer, denoiser and training are still being built; see issues 3, 4 and 9)"
            )
        raise CheckpointError(f"{index}: not a pipeline folder (model_index.json missing)")
    raise CheckpointError(f"{args.model}: pipeline loading is not implemented yet (issue 4)")
