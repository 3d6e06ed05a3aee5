"""Checks an installed mdd-motion from outside the checkout (``build.py wheel --check`` runs it).

    <venv>/bin/python -I check_installed.py README.md WORKDIR

Run in isolated mode (``-I``) by the Python of a fresh virtual environment holding only the
wheel and its dependencies, with the current folder outside the checkout, so that nothing of
the source tree can be imported. Each check prints one line; the first failure raises.
"""

from __future__ import annotations

import importlib.metadata
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def check(name: str):
    def wrap(fn):
        start = time.perf_counter()
        fn()
        print(f"ok  {name} ({time.perf_counter() - start:.1f} s)", flush=True)
        return fn

    return wrap


def run_all(readme: Path, work: Path) -> None:
    prefix = Path(sys.prefix).resolve()

    @check("mdd_core imports from the installed package, not from a checkout")
    def _():
        import mdd_core

        where = Path(mdd_core.__file__).resolve()
        assert prefix in where.parents, f"mdd_core from {where}, not from {prefix}"
        assert importlib.metadata.version("mdd-motion") == mdd_core.__version__

    @check("data files through the package: skeleton template, presets, default model and its credits")
    def _():
        from mdd_core import resources
        from mdd_core.evaluation.evaluator import EvaluatorConfig

        for path in (resources.skeleton_template(), resources.DEFAULT_MODEL_DIR / "model_index.json",
                     resources.DEFAULT_MODEL_DIR / "CREDITS.md", resources.preset_path("small")):
            assert path.is_file() and prefix in path.resolve().parents, f"{path}: missing or outside {prefix}"
        assert EvaluatorConfig.load(resources.preset_path("small")).dim_word > 0
        credits = (resources.DEFAULT_MODEL_DIR / "CREDITS.md").read_text(encoding="utf-8")
        assert "mocap.cs.cmu.edu" in credits and "HumanML3D" in credits

    @check("features: joints_to_features / features_to_joints round trip")
    def _():
        from mdd_core.representation import default_target_joints, features_to_joints, joints_to_features

        rest = default_target_joints()
        t = np.arange(40)[:, None, None]
        joints = rest[None] + np.array([0.02, 0.0, 0.0]) * t  # walking sideways, 2 cm a frame
        features = joints_to_features(joints)
        assert features.shape == (39, 263), features.shape
        back = features_to_joints(features)
        assert np.abs(back - joints[:39]).max() < 1e-3

    @check("mdd generate with the embedded default model")
    def _():
        out = work / "generate"
        cmd = [str(Path(sys.executable).with_name("mdd")), "generate", "a person walks forward", "--length", "2",
               "--steps", "4", "--samples", "2", "--format", "npy,bvh", "--quiet", "--out", str(out)]
        subprocess.run(cmd, check=True, cwd=work, stdin=subprocess.DEVNULL)
        joints = np.load(out / "sample_00.npy")
        assert joints.shape == (40, 22, 3) and np.isfinite(joints).all(), joints.shape
        assert (out / "sample_01.bvh").is_file()

    @check("the README's Python example, as written")
    def _():
        text = readme.read_text(encoding="utf-8")
        block = re.search(r"In Python:\s*```python\n(.*?)```", text, re.S)
        assert block, f"{readme}: no Python example after 'In Python:'"
        code = block.group(1)
        scope: dict = {}
        exec(compile(code, f"{readme}:python-example", "exec"), scope)
        expected = re.search(r"out\.joints\.shape\s*#\s*(\([\d, ]+\))", code)
        assert expected, "the example no longer states out.joints.shape"
        assert scope["out"].joints.shape == eval(expected.group(1)), scope["out"].joints.shape

    @check("the worker (python -m mdd_core.worker) with the default model")
    def _():
        proc = subprocess.Popen([sys.executable, "-m", "mdd_core.worker", "--threads", "1"], cwd=work,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        events = [json.loads(proc.stdout.readline() or "{}")]
        assert events[0].get("event") == "ready", events
        request = {"id": "w1", "cmd": "generate", "model": None, "device": "cpu"}
        sampling = {"samples": 1, "scale": None, "steps": 3, "seed": 1}
        if events[0].get("protocol", 0) >= 3:  # protocol 3: a GenerationRequest of segments [prompt, frames]
            request["request"] = {"segments": [["a person jumps", 40]], **sampling}
        else:
            request.update(prompt="a person jumps", length=40, **sampling)
        proc.stdin.write(json.dumps(request) + "\n")
        proc.stdin.flush()
        for line in proc.stdout:
            events.append(json.loads(line))
            if events[-1].get("event") in ("result", "error"):
                break
        assert events[-1]["event"] == "result", events
        with np.load(events[-1]["path"]) as result:  # read before shutdown: the worker then removes its folder
            joints = result["joints"]
        proc.stdin.write(json.dumps({"cmd": "shutdown"}) + "\n")
        proc.stdin.close()
        assert proc.wait(timeout=60) == 0
        assert joints.shape == (1, 40, 22, 3) and np.isfinite(joints).all(), joints.shape

    @check("the add-on's preferences accept this Python (blender_addon.python_check)")
    def _():
        from blender_addon.python_check import check_python

        status = check_python(sys.executable)
        assert status.ready, status.line


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    run_all(Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve())
