"""The embedded default model in assets/default_model: loads offline, generates plausible motion."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mdd_core.pipeline import DEFAULT_MODEL_DIR, MDDPipeline

pytestmark = pytest.mark.skipif(
    not (DEFAULT_MODEL_DIR / "model_index.json").is_file(), reason=f"no default model in {DEFAULT_MODEL_DIR}"
)


@pytest.fixture(scope="module")
def pipe() -> MDDPipeline:
    return MDDPipeline.from_pretrained()


def test_model_card_and_licences() -> None:
    index = json.loads((DEFAULT_MODEL_DIR / "model_index.json").read_text())
    assert index["skeleton"] == "t2m" and index["fps"] == 20
    licences = " ".join(json.dumps(d) for d in index["training_data"])
    assert "CMU" in licences and "Bandai" not in licences  # nothing non-commercial in the shipped model
    assert all(d["commercial_use"] for d in index["training_data"])
    assert (DEFAULT_MODEL_DIR / "README.md").is_file()
    size = sum(p.stat().st_size for p in DEFAULT_MODEL_DIR.rglob("*") if p.is_file())
    assert size < 60 * 2**20, f"default model is {size / 2**20:.1f} MiB"


def test_generates_plausible_motion_at_the_requested_length(pipe: MDDPipeline) -> None:
    out = pipe("a person walks forward", frames=80, samples=2, steps=10, seed=0)
    joints = out.joints
    assert joints.shape == (2, 80, 22, 3) and np.isfinite(joints).all()
    feet = joints[:, :, [7, 8, 10, 11], 1]
    assert np.abs(feet.min(axis=(1, 2))).max() < 0.25  # the lowest foot stays near the floor
    speed = np.linalg.norm(np.diff(joints[:, :, 0, [0, 2]], axis=1), axis=-1) * 20
    assert speed.max() < 12.0  # m/s: no teleporting root
    again = pipe("a person walks forward", frames=80, samples=2, steps=10, seed=0)
    np.testing.assert_array_equal(again.tokens, out.tokens)


# Tokens the shipped model gives for fixed prompts and seed (48 frames = 12 tokens, 10 steps, the model's default
# guidance), recorded on CPU with one and two torch threads alike. A model that loads but is broken (weights
# shuffled, a part swapped, the sampler changed) gives other tokens. When the default model is retrained or
# the sampler deliberately changes, regenerate them with:
#   .venv/bin/python -c "from mdd_core.pipeline import MDDPipeline; p = MDDPipeline.from_pretrained();
#   [print(repr(s), p(s, frames=48, steps=10, seed=0, output_type='tokens').tokens[0].tolist()) for s in PINNED]"
# (PINNED's prompts) and paste them here.
PINNED = {
    "a person walks forward": [417, 385, 444, 278, 278, 288, 108, 108, 391, 308, 183, 442],
    "a person jumps up and down": [16, 16, 16, 272, 251, 433, 197, 251, 16, 82, 422, 109],
}


@pytest.mark.parametrize("prompt", sorted(PINNED))
def test_pinned_tokens_for_fixed_prompts_and_seed(pipe: MDDPipeline, prompt: str) -> None:
    out = pipe(prompt, frames=48, samples=1, steps=10, seed=0, output_type="tokens")
    assert out.tokens[0].tolist() == PINNED[prompt]
