"""Foot lock measured as ``benchmarks/foot_lock.py`` does: GMD foot skating on Blender's evaluated pose after
retargeting real walks onto a Mixamo-named rig with longer legs, with and without the lock."""

from __future__ import annotations

import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from addon_helpers import fixture_motion  # noqa: E402

from mdd_core.evaluation.physics import foot_skating  # noqa: E402


@pytest.fixture
def target(bpy_scene, foot_lock_bench):
    return foot_lock_bench.mixamo_rig(foot_lock_bench.target_rest())


def test_the_target_has_other_proportions_and_is_measured_in_metres(foot_lock_bench, target):
    from blender_addon import posemath as pm
    from blender_addon import retarget

    rest = foot_lock_bench.target_rest()
    assert pm.bone_lengths(rest)[pm.L_KNEE] / pm.bone_lengths(foot_lock_bench.template_rest_joints())[pm.L_KNEE] == \
        pytest.approx(1.25)  # fmt: skip
    assert retarget.guess_mapping(target)[0] == "MIXAMO" and tuple(target.scale) == pytest.approx((0.01,) * 3)
    walk = fixture_motion("upstream_012314")[:60]
    retarget.retarget_motion(target, walk, name="walk", foot_lock=False)
    got = foot_lock_bench.evaluated_joints(target, range(1, 61))
    lengths = pm.bone_lengths(got)
    assert np.abs(lengths - pm.bone_lengths(rest)).max() < 1e-5  # metres, the target's own segments
    assert got[:, pm.HEAD, 1].min() > 1.0  # Y up


@pytest.mark.parametrize("case", ["upstream_012314", "01_walk_turn"])
def test_foot_lock_lowers_skating_on_a_sliding_walk(foot_lock_bench, target, case):
    walk = foot_lock_bench.sliding(fixture_motion(case), 1.3)  # the root outruns the steps: the feet slide in contact
    assert foot_skating(walk, floor="lowest").ratio > 1.3 * foot_skating(fixture_motion(case), floor="lowest").ratio
    row = foot_lock_bench.measure_clip(target, walk, case)
    plain, locked = row["no lock"], row["lock"]
    assert plain["ratio"] > 0.1
    assert locked["ratio"] < 0.7 * plain["ratio"] and locked["slid_m"] < 0.8 * plain["slid_m"]
    assert row["source"] == foot_lock_bench._skating(walk)


def test_foot_lock_does_not_add_skating_to_real_walks(foot_lock_bench, target):
    for case in ("upstream_012314", "06_tall_walk"):
        row = foot_lock_bench.measure_clip(target, fixture_motion(case), case)
        assert row["lock"]["ratio"] <= row["no lock"]["ratio"] + 0.01, case


def test_the_benchmark_prints_its_table(foot_lock_bench, bpy_scene, tmp_path, capsys):
    out = tmp_path / "rows.json"
    assert foot_lock_bench.main(["--cmu", "0", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| upstream_012314 | sliding |" in text and "| **mean of 3** | sliding |" in text
    rows = json.loads(out.read_text())
    assert [(r["clip"], r["input"]) for r in rows][:2] == [("upstream_012314", "as is"), ("upstream_012314", "sliding")]
    sliding = [r for r in rows if r["input"] == "sliding"]
    assert np.mean([r["lock"]["ratio"] for r in sliding]) < np.mean([r["no lock"]["ratio"] for r in sliding])
