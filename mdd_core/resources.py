"""Where the package's data files are: the skeleton template, the evaluator presets and the default model.

An installed wheel carries the repository's top-level ``assets/`` inside the package, as
``mdd_core/assets/`` (pyproject.toml maps it), and the presets as ``mdd_core/evaluation/presets/``;
both are found through ``importlib.resources``. A checkout (and the add-on's ``vendor/`` copy) has
no ``mdd_core/assets/``: there the folder is ``assets/`` beside ``mdd_core/``. Standard library only,
so the add-on can carry this file into Blender's Python.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

__all__ = ["assets_dir", "skeleton_template", "preset_path", "preset_names", "missing_default_model",
           "DEFAULT_MODEL_DIR"]  # fmt: skip

_PACKAGE = "mdd_core"


def _package_dir(package: str) -> Path:
    """The folder of an imported package; installed wheels are unpacked, so it is a real folder."""
    return Path(str(files(package)))


def assets_dir() -> Path:
    """``mdd_core/assets`` in an installed package, else ``assets/`` beside ``mdd_core/`` (a checkout)."""
    package = _package_dir(_PACKAGE)
    packaged = package / "assets"
    return packaged if packaged.is_dir() else package.parent / "assets"


DEFAULT_MODEL_DIR = assets_dir() / "default_model"  # the embedded default model (SPEC §9 pipeline folder)


def skeleton_template(name: str = "t2m") -> Path:
    """The rest-pose template of a target skeleton (``assets/skeleton/<name>_target_skeleton.json``)."""
    return assets_dir() / "skeleton" / f"{name}_target_skeleton.json"


def _presets_dir() -> Path:
    return _package_dir(_PACKAGE) / "evaluation" / "presets"


def preset_names() -> list[str]:
    """The evaluator size presets shipped with the package (``small``, ...)."""
    folder = _presets_dir()
    return sorted(p.stem for p in folder.glob("*.json")) if folder.is_dir() else []


def preset_path(name: str) -> Path:
    """The JSON file of evaluator preset ``name``; ValueError naming the shipped ones when there is none."""
    path = _presets_dir() / f"{name}.json"
    if not path.is_file():
        raise ValueError(f"evaluator preset {name!r}: not found in {_presets_dir()}; shipped: {preset_names()}")
    return path


def missing_default_model(folder: Path) -> str:
    """Why the default model cannot be loaded from ``folder``, and how to get it (one line)."""
    return (f"{folder}: the default model is not in this installation (looked for model_index.json there); "
            "reinstall mdd-motion from its wheel, which carries the model, or pass a pipeline "
            "folder (--model FOLDER, MDDPipeline.from_pretrained(FOLDER))")
