"""``build.py wheel --check``: the wheel carries its data and works installed in a fresh venv outside the checkout.

The check (tests/wheel/check_installed.py, run by that venv's Python in isolated mode) runs
``mdd generate``, the features, the README's Python example, the worker and the add-on's Worker
Python check. It needs the package registry that serves torch==2.13.0 and the dependencies.
"""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_wheel_works_installed_outside_the_checkout(tmp_path) -> None:
    done = subprocess.run([sys.executable, str(REPO / "build.py"), "wheel", "--check", "--python", sys.executable,
                           "--out", str(tmp_path)], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    assert sum(line.startswith("ok  ") for line in done.stdout.splitlines()) == 7, done.stdout
    [wheel] = tmp_path.glob("mdd_motion-*-py3-none-any.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {n.removeprefix("mdd_core/assets/") for n in names if n.startswith("mdd_core/assets/")}
    source = {p.relative_to(REPO / "assets").as_posix() for folder in ("skeleton", "default_model")
              for p in (REPO / "assets" / folder).rglob("*") if p.is_file()}
    assert shipped == source  # every file of the skeleton template and the model; no previews
    assert {"mdd_core/evaluation/presets/small.json", "blender_addon/blender_manifest.toml",
            "mdd_core/resources.py", "blender_addon/python_check.py"} <= names
    licences = {n.split("/licenses/", 1)[1] for n in names if "/licenses/" in n}
    assert licences == {"LICENSE", "assets/default_model/CREDITS.md", "assets/default_model/LICENSE-HumanML3D.txt"}
    assert not [n for n in names if n.startswith(("tests/", "benchmarks/", "assets/")) or "__pycache__" in n]
