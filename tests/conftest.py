"""Fixtures shared across test folders."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("MDD_SHARED_DATA", REPO.parent / "shared" / "data"))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """A test that needs the real CMU corpus is slow: building it takes ~8 s (``build.py test --fast`` skips it)."""
    for item in items:
        if "cmu_corpus" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The project's shared mocap folder (``../shared/data``), or skip when it is absent."""
    if not (SHARED_DATA / "cmu").is_dir():
        pytest.skip(f"shared mocap data not found at {SHARED_DATA} (set MDD_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def cmu_corpus(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small real CMU corpus: the first two takes of every subject, built by the project's own command."""
    from mdd_core.data.corpus import build_cmu_corpus

    out = tmp_path_factory.mktemp("corpus") / "cmu_small"
    build_cmu_corpus(shared_data, out, takes_per_subject=2)
    return out


@pytest.fixture(scope="session", autouse=True)
def _one_torch_thread():
    """Tiny test models run faster on one thread than on two that wait on each other."""
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
