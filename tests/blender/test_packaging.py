"""``build.py addon``: an extension zip validated by Blender's own tool, installed headless, generating.

The install runs in a fresh process (``BLENDER_USER_RESOURCES`` must be set before ``import bpy``) from
which the repository's ``mdd_core`` is hidden, as in a Blender that knows nothing of the project: the
add-on must then use the numpy-only ``mdd_core`` in its ``vendor/`` folder and generate through the worker
Python set in its preferences.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parents[2]

INSTALL_AND_GENERATE = r"""
import json, sys
zip_path, model, out = sys.argv[1:4]
# Hide the editable install of the project: this process must not see the repository's mdd_core.
is_editable = lambda f: getattr(f, "__module__", "").startswith("__editable__")
sys.meta_path[:] = [f for f in sys.meta_path if not is_editable(f)]
sys.path_hooks[:] = [h for h in sys.path_hooks if not is_editable(h)]
sys.path_importer_cache.clear()
import importlib.util
assert importlib.util.find_spec("mdd_core") is None, "the project's mdd_core is still visible"
import bpy, addon_utils
res = {"install": sorted(bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                                   enable_on_install=True))}
mod = "bl_ext.user_default.mdd_motion"
res["check"] = list(addon_utils.check(mod))
import mdd_core
res["core"] = mdd_core.__file__
prefs = bpy.context.preferences.addons[mod].preferences
prefs.model_dir, prefs.worker_python = model, sys.executable
s = bpy.context.scene.mdd
s.prompt, s.length_unit, s.length_frames, s.samples, s.steps, s.seed = "a person jumps", "FRAMES", 40, 2, 2, 1
try:
    res["generate"] = sorted(bpy.ops.mdd.generate())
except RuntimeError as err:  # in background mode an operator's ERROR report is raised to the caller
    res["generate"], res["error"] = ["CANCELLED"], str(err)
res["actions"] = sorted(a.name for a in bpy.data.actions)
res["tracks"] = [t.name for t in s.target.animation_data.nla_tracks]
# the bone map through the installed package (its vendored mdd_core.mocap matcher): a rig renamed to
# Second Life's bone names, which no preset knows, filled, saved, cleared and loaded back
s.target = None
bpy.ops.mdd.create_rig()
rig = s.target
sl = {"pelvis": "mPelvis", "L_hip": "mHipLeft", "R_hip": "mHipRight", "spine1": "mTorso", "L_knee": "mKneeLeft",
      "R_knee": "mKneeRight", "spine2": "mSpine1", "L_ankle": "mAnkleLeft", "R_ankle": "mAnkleRight",
      "spine3": "mChest", "L_foot": "mFootLeft", "R_foot": "mFootRight", "neck": "mNeck", "L_collar": "mCollarLeft",
      "R_collar": "mCollarRight", "head": "mHead", "L_shoulder": "mShoulderLeft", "R_shoulder": "mShoulderRight",
      "L_elbow": "mElbowLeft", "R_elbow": "mElbowRight", "L_wrist": "mWristLeft", "R_wrist": "mWristRight"}
for joint, bone in sl.items():
    rig.data.bones[joint].name = bone
res["fill"] = sorted(bpy.ops.mdd.fill_bone_map())
res["filled"] = {r.joint: r.bone for r in s.bone_map}
map_path = out + ".map.json"
res["save"] = sorted(bpy.ops.mdd.save_bone_map(filepath=map_path))
s.bone_map.clear()
res["load"] = sorted(bpy.ops.mdd.load_bone_map(filepath=map_path))
res["loaded"] = {r.joint: r.bone for r in s.bone_map}
addon_utils.disable(mod, default_set=True)
res["registered_after_disable"] = hasattr(bpy.types, "MDD_OT_generate")
json.dump(res, open(out, "w"))
"""


INSTALL_AND_FAIL = r"""
import json, sys
zip_path, model, out = sys.argv[1:4]
is_editable = lambda f: getattr(f, "__module__", "").startswith("__editable__")  # as INSTALL_AND_GENERATE
sys.meta_path[:] = [f for f in sys.meta_path if not is_editable(f)]
sys.path_hooks[:] = [h for h in sys.path_hooks if not is_editable(h)]
sys.path_importer_cache.clear()
import os
os.environ["PYTHONPATH"] = sys.argv[4]  # the worker (a child process) runs the checkout the zip was built from
import bpy, addon_utils
res = {"install": sorted(bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                                   enable_on_install=True))}
mod = "bl_ext.user_default.mdd_motion"
import importlib
keying = importlib.import_module(mod + ".keying")
res["keying_module"] = keying.__name__
prefs = bpy.context.preferences.addons[mod].preferences
prefs.model_dir, prefs.worker_python = model, sys.executable
s = bpy.context.scene.mdd
s.prompt, s.length_unit, s.length_frames, s.samples, s.steps, s.seed = "a person jumps", "FRAMES", 40, 1, 2, 1
def boom(*args, **kwargs):
    raise RuntimeError("injected keying failure")
keying._fill_action = boom  # fails after Generate built its rig, inside the installed package
before = sorted(o.name for o in bpy.data.objects)
try:
    res["generate"] = sorted(bpy.ops.mdd.generate())
except RuntimeError as err:  # in background mode an operator's ERROR report is raised to the caller
    res["generate"], res["error"] = ["CANCELLED"], str(err)
res["objects_before"], res["objects_after"] = before, sorted(o.name for o in bpy.data.objects)
res["armatures"], res["actions"] = len(bpy.data.armatures), sorted(a.name for a in bpy.data.actions)
res["target"] = s.target.name if s.target else None
json.dump(res, open(out, "w"))
"""


@pytest.fixture(scope="module")
def addon_zip(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    done = subprocess.run([sys.executable, str(ROOT / "build.py"), "addon", "--out", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Success parsing TOML" in done.stdout  # Blender's validator ran and accepted the manifest
    [zip_path] = out.glob("*.zip")
    return zip_path


def test_zip_layout_manifest_at_the_root_and_bl_info(addon_zip):
    assert addon_zip.name == "mdd_motion-0.1.0.zip"
    with zipfile.ZipFile(addon_zip) as zf:
        names = set(zf.namelist())
        init = zf.read("__init__.py").decode()
    assert {"blender_manifest.toml", "__init__.py", "operators.py", "worker_client.py", "vendor/mdd_core/skeleton.py",
            "vendor/assets/skeleton/t2m_target_skeleton.json"} <= names  # fmt: skip
    assert "bl_info = {" in init and not any("__pycache__" in n or n.startswith("tests/") for n in names)


def test_installed_extension_generates_through_the_worker_with_the_vendored_core(addon_zip, tiny_model, tmp_path):
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"), OMP_NUM_THREADS="1",
               HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1")  # fmt: skip
    env.pop("PYTHONPATH", None)
    script = tmp_path / "install_and_generate.py"
    script.write_text(INSTALL_AND_GENERATE)
    done = subprocess.run([sys.executable, str(script), str(addon_zip), str(tiny_model), str(tmp_path / "r.json")],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180)  # fmt: skip
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["install"] == ["FINISHED"] and res["check"] == [True, True]
    assert res["core"].startswith(str(tmp_path / "user" / "extensions")), res["core"]  # the zip's vendor/ copy
    assert res["generate"] == ["FINISHED"]
    assert res["actions"] == ["a person jumps [0]", "a person jumps [1]"] and len(res["tracks"]) == 2
    assert res["registered_after_disable"] is False
    assert res["fill"] == res["save"] == res["load"] == ["FINISHED"]
    assert res["filled"]["L_elbow"] == "mElbowLeft" and res["filled"]["R_foot"] == "mFootRight"
    assert res["loaded"] == res["filled"]


def test_zip_contents_enable_on_the_legacy_path(addon_zip, tmp_path, bpy_scene):
    """Unzipped into a scripts folder as ``mdd_motion/``, ``addon_utils`` loads it as a plain module via bl_info."""
    import addon_utils

    folder = tmp_path / "addons"
    with zipfile.ZipFile(addon_zip) as zf:
        zf.extractall(folder / "mdd_motion")
    sys.path.append(str(folder))
    try:
        mod = addon_utils.enable("mdd_motion", default_set=True, handle_error=lambda e: (_ for _ in ()).throw(e))
        assert addon_utils.check("mdd_motion") == (True, True) and mod.bl_info["name"] == "MDD Text to Motion"
        prefs = bpy.context.preferences.addons["mdd_motion"].preferences
        assert prefs.device == "CPU" and hasattr(bpy.ops.mdd, "generate") and bpy.context.scene.mdd.samples == 3
    finally:
        addon_utils.disable("mdd_motion", default_set=True)
        sys.path.remove(str(folder))
        for name in [n for n in sys.modules if n == "mdd_motion" or n.startswith("mdd_motion.")]:
            del sys.modules[name]
    assert "mdd_motion" not in bpy.context.preferences.addons


def test_the_rig_reads_the_template_mdd_core_uses():
    """``rig`` reads the skeleton template itself (no scipy in Blender); it must be the one mdd_core reads."""
    import numpy as np

    from blender_addon import posemath as pm
    from blender_addon import rig
    from mdd_core.representation import DEFAULT_TARGET_SKELETON, default_target_joints

    assert rig.template_file() == DEFAULT_TARGET_SKELETON["t2m"].resolve()
    expected = pm.tpose_rest_joints(pm.bone_lengths(default_target_joints()))
    np.testing.assert_array_equal(rig.template_rest_joints(), expected)


def test_installed_extension_rolls_back_a_failure_after_the_rig_was_built(addon_zip, tiny_model, tmp_path):
    """Generate through the installed module (bl_ext.user_default.mdd_motion): keying fails after the new rig
    exists; the rig goes, the error is the failure itself (no ModuleNotFoundError from a checkout-name import)."""
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"), OMP_NUM_THREADS="1",
               HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1")  # fmt: skip
    env.pop("PYTHONPATH", None)
    script = tmp_path / "install_and_fail.py"
    script.write_text(INSTALL_AND_FAIL)
    args = [sys.executable, str(script), str(addon_zip), str(tiny_model), str(tmp_path / "r.json"), str(ROOT)]
    done = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["install"] == ["FINISHED"] and res["keying_module"] == "bl_ext.user_default.mdd_motion.keying"
    assert res["generate"] == ["CANCELLED"]
    assert res["objects_after"] == res["objects_before"] and res["armatures"] == 0 and res["actions"] == []
    assert res["target"] is None and res["error"].strip() == "Error: injected keying failure"
    log = done.stdout + done.stderr
    assert "injected keying failure" in log and "ModuleNotFoundError" not in log and "No module named" not in log


def test_addon_modules_import_each_other_relatively():
    """Inside the add-on, sibling modules are imported relatively: the installed package is not ``blender_addon``."""
    import re

    for path in sorted((ROOT / "blender_addon").glob("*.py")):
        code = [line for line in path.read_text().splitlines() if not line.lstrip().startswith("#")]
        absolute = [line.strip() for line in code if re.match(r"\s*(from|import) blender_addon\b", line)]
        if path.name == "batch.py":  # its ``python -m`` bootstrap, before the package is known
            absolute = [line for line in absolute if line != "from blender_addon.batch import main"]
        assert absolute == [], f"{path.name}: {absolute}"
