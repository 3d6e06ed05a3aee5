"""The ``mdd`` command line.

Each subcommand lives in the module that does the work; that module exposes
``add_arguments(parser)`` and ``run(args) -> int`` (or, for ``"module:name"``, one module holding several
commands, ``add_name_arguments`` and ``run_name``). Modules are imported only when
their command runs, so ``mdd --help`` stays fast and a missing optional dependency
of one command does not break the others.

Errors from the project (bad input, missing files) print as one line on stderr and
exit with code 2; ``--debug`` shows the traceback instead (SPEC §14).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from typing import Any

from mdd_core import __version__
from mdd_core.errors import MDDError

# name -> (module, one-line help). Add a line here when a command's module exists.
COMMANDS: dict[str, tuple[str, str]] = {
    "import": ("mdd_core.data.import_cmd", "build a HumanML3D-layout dataset from mocap files and captions"),
    "corpus": ("mdd_core.data.corpus", "build the CMU + HDM05 + ACCAD (or Bandai Namco) corpus from mocap"),
    "train-vq": ("mdd_core.vq.train", "train the motion VQ-VAE (tokenizer) on a HumanML3D-layout dataset"),
    "tokenize": ("mdd_core.vq.tokenize", "encode a dataset into a token cache with a trained VQ-VAE"),
    "train": ("mdd_core.train_cmd", "train the HSA text head and the denoiser on token caches"),
    "train-peer": ("mdd_core.peers.train",
                   "train a peer on the token caches: AR (T2M-GPT-style) or masked (MoMask-style)"),
    "train-eval": ("mdd_core.evaluation.train", "train Guo et al.'s text-motion evaluator on a dataset"),
    "curves": ("mdd_core.training.curves", "plot training curves of runs (metrics.jsonl) to a PNG"),
    "eval": ("mdd_core.eval_cmd", "score real motion, the VQ-VAE and pipelines (Table 2 protocol)"),
    "render": ("mdd_core.captioner.render_cmd", "render clips to PNG frames (Workbench; needs bpy and libEGL)"),
    "caption-train": ("mdd_core.captioner.train", "train the motion captioner on rendered frames of curated clips"),
    "caption": ("mdd_core.captioner.generate", "write several captions per rendered clip by nucleus sampling"),
    "caption-eval": ("mdd_core.captioner.evaluate", "BLEU-4, ROUGE-L, R-precision, MM-Dist: generated vs human"),
    "caption-filter": ("mdd_core.captioner.filter", "keep captions by MM-Dist and write an automatic-caption dataset"),
    "wmc": ("mdd_core.captioner.wmc", "render, caption, filter: an automatic-caption dataset from motions"),
    "generate": ("mdd_core.generate", "generate motion from a prompt with a trained pipeline"),
    "convert": ("mdd_core.convert_cmd", "convert a published checkpoint (T2M-GPT VQ-VAE, Guo's evaluator) to a folder"),
    "edit": ("mdd_core.edit_cmd:edit", "regenerate a time range of a motion (npy or mocap file) from a prompt"),
    "inbetween": ("mdd_core.edit_cmd:inbetween",
                  "generate a transition from the end of one motion to the start of the next"),
    "extend": ("mdd_core.edit_cmd:extend", "continue a motion (npy or mocap file) with a prompt"),
}

USER_ERRORS = (MDDError, ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError, PermissionError)


def _entry(spec: str, what: str) -> Callable[[Any], Any]:
    """A command's ``add_arguments`` or ``run`` (``what``) in its ``"module"``; for ``"module:name"``,
    ``add_name_arguments`` or ``run_name``."""
    module_name, _, name = spec.partition(":")
    module = importlib.import_module(module_name)
    if not name:
        return getattr(module, what)
    return getattr(module, f"add_{name}_arguments" if what == "add_arguments" else f"run_{name}")


def build_parser(load_arguments_for: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mdd",
        description="DiverseMotion (Motion Discrete Diffusion): text to human motion.",
    )
    parser.add_argument("--version", action="version", version=f"mdd {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_text, description=help_text)
        sp.set_defaults(_module=module_name)
        if name == load_arguments_for:
            _entry(module_name, "add_arguments")(sp)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    debug = "--debug" in argv
    try:
        parser = build_parser(load_arguments_for=command if command in COMMANDS else None)
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 0
        return int(_entry(args._module, "run")(args) or 0)
    except KeyboardInterrupt:
        print("mdd: interrupted", file=sys.stderr)
        return 130
    except USER_ERRORS as exc:
        if debug:
            raise
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"mdd {command or ''}: error: {message}".replace("  ", " "), file=sys.stderr)
        return 2
