"""Fixtures of the captioner tests (helpers in ``captioner_helpers``)."""

from __future__ import annotations

import pytest
from captioner_helpers import CAPTIONS, write_dataset, write_frames


@pytest.fixture
def frames_dir(tmp_path):
    return write_frames(tmp_path / "frames", list(CAPTIONS))


@pytest.fixture
def dataset_dir(tmp_path):
    return write_dataset(tmp_path / "curated")
