"""``mdd train-vq``'s data: the model config, the clips of a split and the random training windows (T2M-GPT)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.training.sampler import EpochSampler, shard
from mdd_core.vq.model import VQVAEConfig


def model_config(spec: str, input_dim: int) -> VQVAEConfig:
    """``--config``: 'default', 'paper' or a config.json whose input size must be the dataset's."""
    if spec == "default":
        return VQVAEConfig.default(input_dim)
    if spec == "paper":
        return VQVAEConfig.paper(input_dim)
    cfg = VQVAEConfig.load(spec)
    if cfg.input_dim != input_dim:
        raise ValueError(f"--config {spec}: input_dim {cfg.input_dim} does not match the dataset's {input_dim}")
    return cfg


def load_split(folder: HumanML3DFolder, split: str, min_frames: int) -> tuple[list[str], list[np.ndarray]]:
    """(ids, motions) of the clips of ``split`` with at least ``min_frames`` frames."""
    ids, clips = [], []
    for clip_id in folder.ids(split):
        if folder.motion_path(clip_id).is_file():
            motion = folder.load_motion(clip_id)
            if len(motion) >= min_frames:
                ids.append(clip_id)
                clips.append(motion)
    return ids, clips


def window_batches(clips: list[np.ndarray], batch_size: int, window: int, seed: int, rank: int, world_size: int
                   ) -> Callable[[int], torch.Tensor]:
    """``get_batch(step)``: one random ``window`` of each clip the epoch sampler draws, this rank's rows only,
    on CPU (the loop moves them); a function of the step, so a resume is exact."""
    sampler = EpochSampler(len(clips), batch_size, seed)

    def get_batch(step: int) -> torch.Tensor:
        idx = sampler.indices(step)
        rng = sampler.rng(step)
        starts = [int(rng.integers(0, len(clips[i]) - window + 1)) for i in idx]
        mine = shard(np.stack([idx, starts], axis=1), rank, world_size)
        return torch.from_numpy(np.stack([clips[i][s : s + window] for i, s in mine]))

    return get_batch
