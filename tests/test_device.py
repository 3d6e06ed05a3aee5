"""default_device: CUDA when present, else CPU; a CUDA device that is not there is a named error."""

import pytest
import torch

from mdd_core.device import default_device


def test_cpu_without_a_gpu_and_cuda_with_one(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert default_device() == torch.device("cpu") and default_device("auto") == torch.device("cpu")
    with pytest.raises(ValueError, match="--device 'cuda': .* sees no CUDA GPU"):
        default_device("cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert default_device() == torch.device("cuda")
    assert default_device("GPU:1") == torch.device("cuda:1")
    assert default_device("cpu") == torch.device("cpu")
    with pytest.raises(ValueError, match="only 2 CUDA device"):
        default_device("cuda:2")
    with pytest.raises(ValueError, match="device 'tpu'"):
        default_device("tpu", argument="device")
