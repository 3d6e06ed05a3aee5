"""mdd_core: DiverseMotion / Motion Discrete Diffusion without Blender.

Nothing here imports ``bpy``; heavy modules (torch models) are imported lazily by
their users so that ``import mdd_core`` stays cheap.
"""

__version__ = "0.1.0"
