"""Packaging: data files found through the package, one version everywhere, the Worker Python check."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import blender_addon
import mdd_core
from blender_addon.python_check import check_python
from mdd_core import resources

REPO = Path(__file__).resolve().parents[1]


def test_one_version_for_the_package_and_the_addon() -> None:
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    assert "version" in pyproject["project"]["dynamic"]
    assert pyproject["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "mdd_core.__version__"}
    manifest = tomllib.loads((REPO / "blender_addon" / "blender_manifest.toml").read_text(encoding="utf-8"))
    assert manifest["version"] == mdd_core.__version__
    assert ".".join(map(str, blender_addon.bl_info["version"])) == mdd_core.__version__


def test_licence_metadata_is_an_spdx_expression_with_its_files() -> None:
    project = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert project["license"] == "MIT"
    assert all((REPO / name).is_file() for name in project["license-files"])
    credits = (REPO / "assets" / "default_model" / "CREDITS.md").read_text(encoding="utf-8")
    assert "mocap.cs.cmu.edu" in credits and "NSF EIA-0196217" in credits and "HumanML3D" in credits


def test_data_files_of_the_checkout() -> None:
    assert resources.skeleton_template().is_file()
    assert (resources.DEFAULT_MODEL_DIR / "model_index.json").is_file()
    from mdd_core.evaluation.evaluator import EvaluatorConfig

    assert "small" in resources.preset_names()
    assert EvaluatorConfig.load(resources.preset_path("small")).dim_word == 384
    with pytest.raises(ValueError, match=r"evaluator preset 'huge': not found in .*shipped: \['small'"):
        resources.preset_path("huge")


def test_installed_assets_come_first(monkeypatch, tmp_path) -> None:
    package = tmp_path / "site-packages" / "mdd_core"
    monkeypatch.setattr(resources, "_package_dir", lambda _name: package)
    package.mkdir(parents=True)
    assert resources.assets_dir() == tmp_path / "site-packages" / "assets"  # a checkout: assets/ beside mdd_core
    (package / "assets" / "skeleton").mkdir(parents=True)
    assert resources.assets_dir() == package / "assets"  # an installed wheel
    assert resources.skeleton_template() == package / "assets" / "skeleton" / "t2m_target_skeleton.json"


def test_train_eval_config_takes_a_preset_name_or_a_file(tmp_path) -> None:
    from mdd_core.evaluation.train_options import _config_file

    assert _config_file("small") == str(resources.preset_path("small"))
    assert _config_file(str(tmp_path / "mine.json")) == str(tmp_path / "mine.json")
    assert _config_file("") == ""


def test_missing_default_model_says_where_it_looked(monkeypatch, tmp_path) -> None:
    from mdd_core import pipeline
    from mdd_core.errors import CheckpointError

    monkeypatch.setattr(pipeline, "DEFAULT_MODEL_DIR", tmp_path / "default_model")
    with pytest.raises(CheckpointError, match="default model is not in this installation") as info:
        pipeline.MDDPipeline.from_pretrained()
    assert str(tmp_path / "default_model") in str(info.value) and "\n" not in str(info.value)


def test_worker_python_check_says_what_is_missing(monkeypatch, tmp_path) -> None:
    monkeypatch.chdir(tmp_path)  # the probe's Python must not find the checkout through its folder
    monkeypatch.setenv("PYTHONPATH", str(REPO))  # this test's mdd_core (an editable install may be another's)
    ready = check_python(sys.executable)
    assert ready.ready and ready.line.startswith("Ready:") and "torch " in ready.line, ready.line
    assert check_python("").ready  # Blender's own Python: this process
    no_model = check_python(sys.executable, str(tmp_path / "none"))
    assert not no_model.ready and f"no model at {tmp_path / 'none'}" in no_model.line
    assert check_python(str(tmp_path / "nothing")).line.endswith(": no such file")
    # a bare venv sees the checkout through PYTHONPATH but has no torch
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(tmp_path / "bare")], check=True)
    bare = check_python(str(tmp_path / "bare" / "bin" / "python"))
    assert not bare.ready and bare.line.endswith("lacks torch: pip install torch==2.13.0 into it"), bare.line
    monkeypatch.delenv("PYTHONPATH")
    bare = check_python(str(tmp_path / "bare" / "bin" / "python"))
    assert bare.line.endswith("lacks mdd_core and torch: pip install mdd-motion into it"), bare.line
    assert "\n" not in bare.line
