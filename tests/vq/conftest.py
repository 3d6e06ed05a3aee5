import pytest
from vq_helpers import write_synthetic_dataset


@pytest.fixture
def synthetic_dataset(tmp_path):
    return write_synthetic_dataset(tmp_path / "synthetic")
