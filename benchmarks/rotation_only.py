"""What keying rotations only (root location only, the rig's fixed skeleton) costs in joint positions.

    .venv/bin/python benchmarks/rotation_only.py [--generated DIR ...] [--json out.json]

For each clip an SMPL-22 rig is built with the clip's median bone lengths
(``posemath.fit_rest_joints``, what Generate and the batch command build) and keyed twice with
``keying.key_motion``: ``exact_joints=True`` (location keys where a bone's length varies) and
``exact_joints=False`` (rotations only). The evaluated pose (Blender's, ``frame_set`` per frame)
is compared with the source joints: mean and max distance over joints and frames (mm), and the
clip's bone-length spread (max over bones of (max - min) / median length, %).

Clips: the real HumanML3D joints ``upstream_012314`` and the six fixtures (``tests/fixtures``),
plus every ``sample_*.npy`` under each ``--generated`` folder (``mdd generate ... --format npy``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402

from blender_addon import keying, rig  # noqa: E402
from blender_addon import posemath as pm  # noqa: E402
from blender_addon.operators import rig_joints  # noqa: E402

FIXTURES = ROOT / "tests" / "fixtures" / "humanml3d_repr"
CASES = ("upstream_012314", "01_walk_turn", "02_turn_in_place", "03_jump", "04_sit_down", "05_crouch_arms_away",
         "06_tall_walk")  # fmt: skip


def fixture(case: str) -> np.ndarray:
    data = np.load(FIXTURES / f"{case}.npz")
    return data["joints" if case.startswith("upstream") else "global_positions"].astype(np.float64)


def measure(joints: np.ndarray) -> dict[str, float]:
    """Errors (mm) of both keyings of one clip (T, 22, 3) against it, and its bone-length spread (%)."""
    lengths = pm.bone_lengths(joints)[:, 1:]
    spread = float(((lengths.max(0) - lengths.min(0)) / np.median(lengths, 0)).max() * 100)
    out = {"frames": len(joints), "bone_spread_pct": spread}
    for exact in (True, False):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = bpy.context.scene
        obj = rig.build_rig(scene, pm.fit_rest_joints(joints))
        keyed = keying.key_motion(obj, joints, name="clip", exact_joints=exact)
        err = np.linalg.norm(rig_joints(obj, scene, np.arange(1, len(joints) + 1)) - joints, axis=-1) * 1e3
        key = "exact" if exact else "rotation"
        out[f"{key}_mean_mm"], out[f"{key}_max_mm"] = float(err.mean()), float(err.max())
        out[f"{key}_location_bones"] = len(keyed.location_bones[0])
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--generated", type=Path, action="append", default=[], help="folder of sample_*.npy")
    ap.add_argument("--json", type=Path, help="write the figures here")
    args = ap.parse_args()
    clips = {case: fixture(case) for case in CASES}
    for folder in args.generated:
        for path in sorted(folder.rglob("sample_*.npy")):
            clips[f"{path.parent.name}/{path.stem}"] = np.load(path, allow_pickle=False).astype(np.float64)
    rows = {name: measure(j) for name, j in clips.items()}
    print(f"{'clip':28s} {'spread %':>8s} {'exact mean/max mm':>18s} {'rotation mean/max mm':>21s} {'loc bones':>9s}")
    for name, r in rows.items():
        exact = f"{r['exact_mean_mm']:8.3f} / {r['exact_max_mm']:7.3f}"
        rotation = f"{r['rotation_mean_mm']:10.1f} / {r['rotation_max_mm']:7.1f}"
        print(f"{name:28s} {r['bone_spread_pct']:8.1f} {exact} {rotation} {r['exact_location_bones']:9d}")
    gen = [r for n, r in rows.items() if "/" in n]
    if gen:
        mean = np.mean([r["rotation_mean_mm"] for r in gen])
        worst = max(gen, key=lambda r: r["rotation_max_mm"])
        print(
            f"generated ({len(gen)} clips): rotation-only mean {mean:.1f} mm, "
            f"worst max {worst['rotation_max_mm']:.1f} mm"
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
