"""Import of real motion capture (the paper's "Motion Preprocess" stage).

BVH (any hierarchy) and CMU ASF/AMC files, plain or ``.xz``, become SMPL-22 joint positions
in metres, Y up, at 20 fps, cut into windows of 40..196 frames::

    from mdd_core.mocap import import_file, import_folder
    take = import_file("cmu/asf_amc/02/02_03.amc.xz")     # rig, units, true fps found automatically
    results, failures = import_folder(["cmu/", "bandai_namco/"])

Modules: ``bvh`` and ``asf_amc`` (parsers + forward kinematics), ``rigs`` (name-mapping
presets to SMPL-22), ``fps`` (true frame rates), ``convert`` (units, T-pose frame,
resampling, windows, batch import), ``check`` (``python -m mdd_core.mocap.check DIR``).
"""

from mdd_core.mocap.asf_amc import AMCMotion, ASFSkeleton, amc_world_positions, read_amc, read_asf
from mdd_core.mocap.bvh import BVHData, bvh_world_positions, read_bvh
from mdd_core.mocap.convert import (
    ImportedMotion,
    SourceMotion,
    figure_height,
    import_file,
    import_folder,
    load_motion,
    move_to_origin,
    resample,
    split_windows,
    to_smpl22,
    window_bounds,
)
from mdd_core.mocap.fps import read_fps_table, resolve_fps, trial_id
from mdd_core.mocap.rigs import PRESETS, RigPreset, UnknownRigError, detect_rig, get_rig

__all__ = [
    "AMCMotion", "ASFSkeleton", "BVHData", "ImportedMotion", "PRESETS", "RigPreset", "SourceMotion",
    "UnknownRigError", "amc_world_positions", "bvh_world_positions", "detect_rig", "figure_height", "get_rig",
    "import_file", "import_folder", "load_motion", "move_to_origin", "read_amc", "read_asf", "read_bvh",
    "read_fps_table", "resample", "resolve_fps", "split_windows", "to_smpl22", "trial_id", "window_bounds",
]  # fmt: skip
