"""Fixtures for the add-on tests; bpy tests skip when the module is missing."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture
def bpy_scene():
    """A factory-empty scene (20 fps is set by the keying)."""
    bpy = pytest.importorskip("bpy")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory):
    """A saved tiny MDD pipeline (``tests/test_pipeline.py``'s: 16 codes, T = 10, the local MiniLM)."""
    from test_pipeline import tiny_pipeline

    folder = tmp_path_factory.mktemp("tiny_model") / "model"
    tiny_pipeline().save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def one_thread_workers():
    """Workers started in this module use one torch thread; all are shut down at its end."""
    from blender_addon import worker_client

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("OMP_NUM_THREADS", "1")
        yield
        worker_client.close_workers()


@pytest.fixture(scope="session")
def foot_lock_bench():
    """``benchmarks/foot_lock.py`` as a module: its rigs and measures are what the foot-lock tests check."""
    import importlib.util

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "foot_lock.py"
    spec = importlib.util.spec_from_file_location("foot_lock_benchmark", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
