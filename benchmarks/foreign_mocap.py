"""Foreign mocap files as imported: rig, height and duration, and the README's filmstrip of them.

    .venv/bin/python benchmarks/foreign_mocap.py [--out assets/previews/foreign_mocap.png]

The real files of ``tests/data/mocap/foreign`` (sources and licences in its LICENSE.md), imported
without options; FAIR1 (Z up, 46.6 units tall) with the ``--unit`` its error names.
"""
import argparse
import re
from pathlib import Path

from mdd_core.errors import MotionFormatError
from mdd_core.export.preview import save_filmstrip
from mdd_core.mocap import import_file
from mdd_core.mocap.convert import figure_height

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", type=Path, default=Path("assets/previews/foreign_mocap.png"))
args = parser.parse_args()
root = Path(__file__).resolve().parents[1] / "tests" / "data" / "mocap" / "foreign"
rows, caps = [], []
for name, label in [("animated_drawings_rokoko_jesse_dance.bvh.xz", "Rokoko Studio"),
                    ("bvh_matlab_optitrack_louise.bvh.xz", "OptiTrack Arena"),
                    ("bvh_matlab_neuron_milad.bvh.xz", "Perception Neuron"),
                    ("animated_drawings_fair1_dab.bvh.xz", "FAIR1, Z up")]:
    path = root / name
    try:
        m = import_file(path)
    except MotionFormatError as exc:
        unit = float(re.search(r"--unit ([0-9.e-]+)", str(exc)).group(1))
        m = import_file(path, unit=unit)
        label += f" (--unit {unit:g})"
    rows.append(m.joints)
    caps.append(f"{label}: {m.rig}, {figure_height(m.joints[0]):.2f} m, {len(m.joints) / 20:.1f} s")
    print(caps[-1])
print(save_filmstrip(args.out, rows, caps, frames=6))
