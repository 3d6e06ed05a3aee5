"""Which items a step trains on, as a pure function of (seed, step): exact resume, per-rank shards.

Items are visited epoch by epoch, each epoch a fresh permutation (``shuffle=True`` as the reference
loaders; an epoch's tail continues into the next instead of being dropped). The global batch of a
step is the same whatever the number of processes; rank r takes the r-th slice. Resuming needs only
the step: no iterator state to save.
"""

from __future__ import annotations

import numpy as np


class EpochSampler:
    def __init__(self, n_items: int, global_batch: int, seed: int) -> None:
        if n_items < 1:
            raise ValueError("the sampler needs at least one item")
        if global_batch < 1:
            raise ValueError(f"global batch must be >= 1, got {global_batch}")
        self.n_items, self.global_batch, self.seed = n_items, global_batch, seed
        self._perms: dict[int, np.ndarray] = {}

    def _perm(self, epoch: int) -> np.ndarray:
        if epoch not in self._perms:
            if len(self._perms) > 4:
                self._perms.pop(min(self._perms))
            self._perms[epoch] = np.random.default_rng([self.seed, 0, epoch]).permutation(self.n_items)
        return self._perms[epoch]

    def indices(self, step: int) -> np.ndarray:
        """Item indices of the global batch of ``step``."""
        pos = step * self.global_batch + np.arange(self.global_batch)
        return np.array([self._perm(int(p // self.n_items))[p % self.n_items] for p in pos], dtype=np.int64)

    def rng(self, step: int) -> np.random.Generator:
        """A generator private to ``step`` (e.g. for random crops of the global batch)."""
        return np.random.default_rng([self.seed, 1, step])


def shard(batch: np.ndarray, rank: int, world: int) -> np.ndarray:
    """Rank ``rank``'s equal slice of a global batch (its size must divide by ``world``)."""
    if len(batch) % world:
        raise ValueError(f"global batch {len(batch)} does not divide among {world} processes")
    per = len(batch) // world
    return batch[rank * per : (rank + 1) * per]
