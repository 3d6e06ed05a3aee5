"""Motion export: BVH files (``bvh``), stick-figure previews (``preview``) and the
joint-rotation solver they share with the Blender add-on (``joint_rotations``).

Submodules are imported by their users; nothing here loads torch.
"""
