"""Tiny seeded VQ-VAEs and a synthetic dataset in HumanML3D layout (imported by the VQ tests)."""

from __future__ import annotations

import numpy as np
import torch

from mdd_core.data.humanml3d import Caption, DatasetInfo, DatasetWriter
from mdd_core.vq.model import VQVAE, VQVAEConfig


def tiny_config(**overrides) -> VQVAEConfig:
    return VQVAEConfig(**{"input_dim": 263, "width": 32, "code_dim": 16, "nb_code": 32, "depth": 2, **overrides})


def tiny_model(seed: int = 0, **overrides) -> VQVAE:
    torch.manual_seed(seed)
    return VQVAE(tiny_config(**overrides))


def write_synthetic_dataset(root, n_train: int = 12, n_val: int = 4, n_test: int = 2, seed: int = 0):
    """Smooth sinusoidal 263-D features (learnable, varied per clip); lengths 64..119 frames."""
    rng = np.random.default_rng(seed)
    writer = DatasetWriter(root, DatasetInfo(name="synthetic", source="synthetic"), overwrite=True)
    freq = rng.uniform(0.05, 0.4, size=(4, 263))
    amp = rng.normal(size=(4, 263)) * 0.1
    splits = ["train"] * n_train + ["val"] * n_val + ["test"] * n_test
    for k, split in enumerate(splits):
        t = np.arange(int(rng.integers(64, 120)))[:, None]
        phase = rng.uniform(0, 2 * np.pi, size=(4, 1))
        f = sum(amp[i] * np.sin(freq[i] * t + phase[i]) for i in range(4)).astype(np.float32)
        f[:, 3] += 0.9  # root height
        joints = np.zeros((len(t), 22, 3), np.float32)
        writer.add(f"{k:04d}", f, joints, [Caption("a person moves")], split)
    return writer.finish()
