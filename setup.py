"""The one thing pyproject.toml cannot say: ship the top-level ``assets/`` inside the package.

The repository keeps ``assets/`` at its top level (README "Layout"); the wheel carries the skeleton
template and the default model as ``mdd_core/assets/``, where ``mdd_core.resources`` finds them
through ``importlib.resources``. The README's previews (``assets/previews/``) stay out of the wheel.
"""

from setuptools import find_namespace_packages, setup

# Data-only folders, each a package so that setuptools ships their files without a warning.
ASSET_FOLDERS = find_namespace_packages(where="assets", include=["skeleton", "default_model", "default_model.*"])

setup(
    packages=[
        *find_namespace_packages(include=["mdd_core*", "blender_addon*"]),
        "mdd_core.assets",
        *(f"mdd_core.assets.{name}" for name in ASSET_FOLDERS),
    ],
    package_dir={"mdd_core.assets": "assets"},
    package_data={
        **{f"mdd_core.assets.{name}": ["*"] for name in ASSET_FOLDERS},
        "mdd_core.evaluation": ["presets/*"],
        "blender_addon": ["blender_manifest.toml", "README.md"],
    },
)
