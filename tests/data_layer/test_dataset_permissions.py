"""A written dataset is as readable as any file the user writes: its modes follow the umask."""

import os
import stat

import numpy as np
import pytest

from mdd_core.data.humanml3d import Caption, DatasetInfo, DatasetWriter


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_dataset_modes_follow_the_umask(tmp_path, umask):
    previous = os.umask(umask)
    try:
        writer = DatasetWriter(tmp_path / "data", DatasetInfo(name="modes", source="test"))
        x = np.zeros((48, 263), np.float32)
        writer.add("c000", x, np.zeros((48, 22, 3), np.float32), [Caption("a person walks")], "train")
        root = writer.finish()
    finally:
        os.umask(previous)
    folders = [root, *(p for p in root.rglob("*") if p.is_dir())]
    files = [p for p in root.rglob("*") if p.is_file()]
    assert len(folders) == 4 and len(files) >= 8
    for p in folders:
        assert stat.S_IMODE(p.stat().st_mode) == 0o777 & ~umask, p
    for p in files:
        assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~umask, p
