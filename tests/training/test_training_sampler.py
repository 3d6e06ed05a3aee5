import numpy as np
import pytest

from mdd_core.training.sampler import EpochSampler, shard


def test_each_epoch_visits_every_item_once_and_steps_are_pure():
    s = EpochSampler(n_items=10, global_batch=4, seed=3)
    seen = np.concatenate([s.indices(step) for step in range(5)])  # 20 draws = 2 epochs
    assert sorted(seen[:10]) == list(range(10)) and sorted(seen[10:]) == list(range(10))
    assert not np.array_equal(seen[:10], seen[10:])  # a fresh permutation each epoch
    fresh = EpochSampler(n_items=10, global_batch=4, seed=3)
    assert np.array_equal(fresh.indices(3), s.indices(3))  # no iterator state: resume needs the step only
    assert fresh.rng(3).integers(1000) == s.rng(3).integers(1000)
    assert not np.array_equal(EpochSampler(10, 4, seed=4).indices(0), s.indices(0))


def test_shards_partition_the_global_batch():
    batch = np.arange(8)
    parts = [shard(batch, r, 2) for r in range(2)]
    assert np.array_equal(np.concatenate(parts), batch)
    with pytest.raises(ValueError, match="does not divide"):
        shard(np.arange(7), 0, 2)
