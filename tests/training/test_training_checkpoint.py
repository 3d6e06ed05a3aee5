import json

import pytest
import torch

from mdd_core.errors import CheckpointError
from mdd_core.io import atomic_folder
from mdd_core.training.checkpoint import (
    flatten_optimizer_state,
    latest_checkpoint,
    read_checkpoint,
    unflatten_optimizer_state,
    write_checkpoint,
)


def _adamw_after_steps(n: int):
    torch.manual_seed(0)
    model = torch.nn.Linear(3, 2)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-2, betas=(0.9, 0.99))
    for _ in range(n):
        opt.zero_grad()
        model(torch.randn(4, 3)).pow(2).sum().backward()
        opt.step()
    return model, opt


def test_optimizer_state_round_trips_without_pickle():
    model, opt = _adamw_after_steps(3)
    tensors, rest = flatten_optimizer_state(opt.state_dict())
    json.dumps(rest)  # the non-tensor part is plain JSON
    assert all(torch.is_tensor(v) for v in tensors.values())
    model2, opt2 = _adamw_after_steps(0)
    model2.load_state_dict(model.state_dict())
    copies = {k: v.clone() for k, v in tensors.items()}  # as read back from a file
    opt2.load_state_dict(unflatten_optimizer_state(copies, json.loads(json.dumps(rest))))
    torch.manual_seed(5)
    x = torch.randn(4, 3)
    for m, o in ((model, opt), (model2, opt2)):
        o.zero_grad()
        m(x).pow(2).sum().backward()
        o.step()
    assert torch.equal(model.weight, model2.weight) and torch.equal(model.bias, model2.bias)


def test_atomic_folder_replaces_or_leaves_untouched(tmp_path):
    target = tmp_path / "ckpt"
    with atomic_folder(target) as tmp:
        (tmp / "a.txt").write_text("one")
    with pytest.raises(RuntimeError), atomic_folder(target) as tmp:
        (tmp / "a.txt").write_text("two")
        raise RuntimeError("killed midway")
    assert (target / "a.txt").read_text() == "one"
    with atomic_folder(target) as tmp:
        (tmp / "b.txt").write_text("three")
    assert sorted(p.name for p in target.iterdir()) == ["b.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt"]


def test_latest_pointer_and_pruning(tmp_path):
    assert latest_checkpoint(tmp_path) is None
    state = {"w": torch.ones(2)}
    for step in (4, 8, 12):
        write_checkpoint(tmp_path, step, state, None, {"rng": torch.zeros(3)}, {"x": step}, keep=2)
    assert latest_checkpoint(tmp_path).name == "step_00000012"
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_dir()) == ["step_00000008", "step_00000012"]
    model_state, tensors, meta = read_checkpoint(latest_checkpoint(tmp_path))
    assert meta["step"] == 12 and meta["x"] == 12 and torch.equal(model_state["w"], state["w"])


def test_foreign_or_broken_checkpoints_are_refused(tmp_path):
    folder = write_checkpoint(tmp_path, 1, {"w": torch.ones(2)}, None, {}, {})
    meta = json.loads((folder / "state.json").read_text())
    (folder / "state.json").write_text(json.dumps({**meta, "format": "something-else"}))
    with pytest.raises(CheckpointError, match="not a training state"):
        read_checkpoint(folder)
    (folder / "state.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="state.json"):
        read_checkpoint(folder)
    (tmp_path / "latest").write_text("step_00000099\n")  # a stale pointer: the step folder is recovered
    assert latest_checkpoint(tmp_path) == folder
    import shutil

    shutil.rmtree(folder)
    with pytest.raises(CheckpointError, match="does not exist"):
        latest_checkpoint(tmp_path)
