"""``PeerPipeline``: VQ-VAE + HSA text encoder + a peer model (AR or masked), called like ``MDDPipeline``.

    pipe = PeerPipeline.from_pretrained("runs/ar/pipeline")
    out = pipe(["a person walks forward"], frames=[120], samples=4, seed=0)  # an MDDOutput

``__call__`` takes MDDPipeline's arguments as far as the evaluation (``pipeline_source``) and the
benchmarks use them: prompts, ``frames`` (or ``seconds``), ``samples``, ``scale``, ``steps`` (the masked
peer's decoding iterations; the AR peer has none and ignores it), ``seed``; it returns an ``MDDOutput``.
With ``frames`` given the lengths are given (the regime MDD is evaluated in); an AR peer also accepts
``frames=None`` and then predicts the length with its END token (T2M-GPT's own regime).

On disk::

    model_index.json   _class_name PeerPipeline, kind (ar | masked), components, skeleton, fps, sampling
    vq_vae/            config.json, model.safetensors
    text_encoder/      config.json (the frozen backbone's reference), model.safetensors (the peer's HSA head)
    peer/              config.json, model.safetensors

Only the classes of :data:`KINDS` and the two shared components are ever instantiated.
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

from mdd_core import __version__
from mdd_core.errors import CheckpointError
from mdd_core.io import atomic_folder, atomic_write_text, read_json
from mdd_core.peers.ar import ARTransformer
from mdd_core.peers.masked import DEFAULT_ITERATIONS, DEFAULT_SCALE, MaskedTransformer
from mdd_core.pipeline import (
    INDEX_NAME,
    MDDOutput,
    MDDPipeline,
    TorchComponents,
    _load_text_encoder,
    check_index_header,
    frame_limits,
)
from mdd_core.pretrained import CONFIG_NAME, WEIGHTS_NAME
from mdd_core.skeleton import get_skeleton
from mdd_core.text.hsa import HSATextEncoder
from mdd_core.validation import check_prompts, check_samples, check_scale, check_seed, check_steps
from mdd_core.vq.model import VQVAE

INDEX_FORMAT_VERSION = 1
KINDS: dict[str, tuple[str, str]] = {"ar": ("mdd_core.peers.ar", "ARTransformer"),
                                     "masked": ("mdd_core.peers.masked", "MaskedTransformer")}
PEER_CLASSES: dict[str, type] = {"ar": ARTransformer, "masked": MaskedTransformer}
SHARED_COMPONENTS = {"vq_vae": ("mdd_core.vq.model", "VQVAE"), "text_encoder": ("mdd_core.text.hsa", "HSATextEncoder")}
MAX_ITERATIONS = 100
# Sampling defaults written to model_index.json: T2M-GPT samples unguided at temperature 1; MoMask's base
# layer decodes in 10 iterations with cond_scale 4 (s = 3 in MDD's convention, see sampling.guided).
DEFAULT_SAMPLING: dict[str, dict[str, Any]] = {
    "ar": {"scale": 0.0, "temperature": 1.0, "top_k": 0},
    "masked": {"scale": DEFAULT_SCALE, "steps": DEFAULT_ITERATIONS, "temperature": 1.0, "top_k": 0},
}
LENGTH_REGIME = "given length: exactly frames / 4 tokens (END masked out for the AR peer), as MDD is evaluated"


def peer_kind(peer: Any) -> str:
    for kind, cls in PEER_CLASSES.items():
        if isinstance(peer, cls):
            return kind
    raise ValueError(f"not a peer model: {type(peer).__name__}")


class PeerPipeline(TorchComponents):
    """Text -> peer tokens -> features -> joints, as ``MDDPipeline`` (same output, same checks)."""

    components = ("vq_vae", "text_encoder", "peer")  # the torch modules (device, to)

    # Borrowed from MDDPipeline: they read only the frame limits, fps and the text encoder.
    frames_from_seconds = MDDPipeline.frames_from_seconds
    _lengths = MDDPipeline._lengths
    _check_prompt_tokens = MDDPipeline._check_prompt_tokens
    _decode = MDDPipeline._decode
    _output = MDDPipeline._output
    set_progress_bar_config = MDDPipeline.set_progress_bar_config

    def __init__(self, vq_vae: VQVAE, text_encoder: HSATextEncoder, peer: ARTransformer | MaskedTransformer, *,
                 skeleton: str = "t2m", fps: float | None = None, training_data: Sequence[dict[str, Any]] = (),
                 sampling: dict[str, Any] | None = None) -> None:
        self.kind = peer_kind(peer)
        self.vq_vae, self.text_encoder, self.peer = vq_vae, text_encoder, peer
        self.skeleton = get_skeleton(skeleton)
        self.fps = float(self.skeleton.fps if fps is None else fps)
        self.training_data = [dict(d) for d in training_data]
        unknown = sorted(set(sampling or {}) - set(DEFAULT_SAMPLING[self.kind]))
        if unknown:
            raise ValueError(f"unknown sampling defaults for a {self.kind} peer: {unknown}")
        self.sampling = {**DEFAULT_SAMPLING[self.kind], **(sampling or {})}
        problems = []
        if vq_vae.config.nb_code != peer.config.num_codes:
            problems.append(f"codes: VQ-VAE {vq_vae.config.nb_code}, peer {peer.config.num_codes}")
        if text_encoder.config.output_dim != peer.config.condition_dim:
            problems.append(f"text encoder output {text_encoder.config.output_dim} != peer condition_dim "
                            f"{peer.config.condition_dim}")
        if vq_vae.config.input_dim != self.skeleton.feature_dim:
            problems.append(f"VQ-VAE features are {vq_vae.config.input_dim}-D, skeleton {self.skeleton.name} has "
                            f"{self.skeleton.feature_dim}")
        if problems:
            raise ValueError("pipeline components do not fit together: " + "; ".join(problems))
        self.frames_per_token = vq_vae.config.frames_per_token
        self.min_frames, self.max_frames = frame_limits(self.skeleton, self.frames_per_token, peer.config.max_tokens)
        self._progress = {"disable": True}
        for module in (vq_vae, text_encoder, peer):
            module.eval()

    # -- generation -----------------------------------------------------------------------------

    def __call__(self, prompt: str | Sequence[str], frames: int | Sequence[int] | None = None, samples: int = 1,
                 scale: float | None = None, steps: int | None = None, seed: int | None = None,
                 callback: Callable[[int, int], bool | None] | None = None, *,
                 seconds: float | Sequence[float] | None = None, temperature: float | None = None,
                 top_k: int | None = None, output_type: str = "joints") -> MDDOutput:
        """Generate ``samples`` motions per prompt (rows prompt-major, as ``MDDPipeline``).

        ``frames``/``seconds``: the given lengths; with an AR peer ``frames=None`` (and no ``seconds``)
        lets the model predict each length. ``scale``: guidance s (0: none; default the model's).
        ``steps``: the masked peer's iterations (default the model's); the AR peer ignores it.
        """
        if output_type not in ("joints", "tokens"):
            raise ValueError(f"output_type must be 'joints' or 'tokens', got {output_type!r}")
        prompts = check_prompts(prompt)
        predicted = self.kind == "ar" and frames is None and seconds is None
        lengths = None if predicted else self._lengths(frames, seconds, len(prompts))
        samples = check_samples(samples)
        scale = check_scale(self.sampling["scale"] if scale is None else scale)
        iterations = None
        if self.kind == "masked":
            iterations = check_steps(self.sampling["steps"] if steps is None else steps, MAX_ITERATIONS)
        temperature = float(self.sampling["temperature"] if temperature is None else temperature)
        top_k = int(self.sampling["top_k"] if top_k is None else top_k)
        seed = secrets.randbits(63) if seed is None else check_seed(seed)
        self._check_prompt_tokens(prompts, isinstance(prompt, str))
        rows = len(prompts) * samples
        row_tokens = None if lengths is None else [n // self.frames_per_token for n in lengths for _ in range(samples)]

        with torch.inference_mode():
            text = self.text_encoder(prompts)
            index = torch.arange(len(prompts), device=text.states.device).repeat_interleave(samples)
            states, mask = text.states[index], text.mask[index]
            null = None
            if scale > 0:
                n = self.text_encoder.null(1)
                null = (n.states, n.mask)
            generator = torch.Generator().manual_seed(seed)
            if self.kind == "ar":
                tokens, token_lengths = self.peer.generate(
                    states, mask, row_tokens, generator=generator, null=null, scale=scale, temperature=temperature,
                    top_k=top_k, min_tokens=self.min_frames // self.frames_per_token,
                    callback=_cancellable(callback))
                token_lengths = token_lengths.clamp(min=self.min_frames // self.frames_per_token)
            else:
                tokens = self.peer.generate(states, mask, row_tokens, generator=generator, iterations=iterations,
                                            null=null, scale=scale, temperature=temperature, top_k=top_k,
                                            callback=_cancellable(callback))
                token_lengths = torch.tensor(row_tokens)
            row_frames = [int(n) * self.frames_per_token for n in token_lengths.cpu()]
            tokens = tokens[:, : max(row_frames) // self.frames_per_token]
            pad = self.vq_vae.config.nb_code + 1  # MDD's PAD id in MDDOutput.tokens
            positions = torch.arange(tokens.shape[1], device=tokens.device)[None, :]
            valid = positions < token_lengths.to(tokens.device)[:, None]
            tokens = torch.where(valid, tokens, pad)
            features = self._decode(tokens.clamp(max=self.vq_vae.config.nb_code - 1), row_frames) \
                if output_type == "joints" else None
        assert len(row_frames) == rows
        return self._output(tokens, features, row_frames, [p for p in prompts for _ in range(samples)], seed)

    # -- disk -----------------------------------------------------------------------------------

    def model_index(self) -> dict[str, Any]:
        return {
            "_class_name": type(self).__name__,
            "_format_version": INDEX_FORMAT_VERSION,
            "kind": self.kind,
            "mdd_version": __version__,
            "components": {**{k: list(v) for k, v in SHARED_COMPONENTS.items()}, "peer": list(KINDS[self.kind])},
            "skeleton": self.skeleton.name,
            "fps": self.fps,
            "frames_per_token": self.frames_per_token,
            "text_backbone": self.text_encoder.config.backbone,
            "training_data": self.training_data,
            "sampling": dict(self.sampling),
            "length_regime": LENGTH_REGIME,
        }

    def save_pretrained(self, folder: str | os.PathLike) -> None:
        """Write the pipeline folder atomically."""
        with atomic_folder(Path(folder)) as tmp:
            self.vq_vae.save_pretrained(tmp / "vq_vae")
            self.text_encoder.save_pretrained(tmp / "text_encoder")
            self.peer.save_pretrained(tmp / "peer")
            atomic_write_text(tmp / INDEX_NAME, json.dumps(self.model_index(), indent=2) + "\n")

    @classmethod
    def from_pretrained(cls, folder: str | os.PathLike, device: str | torch.device = "cpu", *,
                        text_backbone: str | None = None) -> PeerPipeline:
        folder = Path(folder)
        index_path = folder / INDEX_NAME
        if not index_path.is_file():
            raise CheckpointError(f"{folder}: not a peer pipeline folder ({INDEX_NAME} not found)")
        index = read_json(index_path)
        kind = read_index(index, index_path)
        for name in ("vq_vae", "text_encoder", "peer"):
            for file in (CONFIG_NAME, WEIGHTS_NAME):
                if not (folder / name / file).is_file():
                    raise CheckpointError(f"{folder / name / file}: file not found (a peer pipeline folder needs it)")
        vq_vae = VQVAE.from_pretrained(folder / "vq_vae")
        text_encoder = _load_text_encoder(folder / "text_encoder", text_backbone)
        peer = PEER_CLASSES[kind].from_pretrained(folder / "peer")
        try:
            pipe = cls(vq_vae, text_encoder, peer, skeleton=index["skeleton"], fps=index["fps"],
                       training_data=index.get("training_data", []), sampling=index.get("sampling"))
        except (ValueError, KeyError, TypeError) as exc:
            raise CheckpointError(f"{index_path}: {exc}") from None
        return pipe.to(device)


def read_index(index: dict[str, Any], path: Path) -> str:
    """The kind of a peer pipeline's ``model_index.json``, or a CheckpointError saying what is wrong."""
    check_index_header(index, path, PeerPipeline.__name__, INDEX_FORMAT_VERSION, "a peer pipeline")
    kind = index.get("kind")
    if kind not in KINDS:
        raise CheckpointError(f"{path}: kind must be one of {sorted(KINDS)}, got {kind!r}")
    expected = {**{k: list(v) for k, v in SHARED_COMPONENTS.items()}, "peer": list(KINDS[kind])}
    if index.get("components") != expected:
        raise CheckpointError(f"{path}: components must be {expected}, got {index.get('components')!r}")
    for key in ("skeleton", "fps"):
        if key not in index:
            raise CheckpointError(f"{path}: missing {key!r}")
    return kind


def peer_sampling(folder: str | os.PathLike) -> tuple[str, dict[str, Any]]:
    """(kind, sampling defaults) of a peer folder, read from its ``model_index.json`` alone."""
    path = Path(folder) / INDEX_NAME
    if not path.is_file():
        raise CheckpointError(f"{folder}: not a peer pipeline folder ({INDEX_NAME} not found)")
    index = read_json(path)
    kind = read_index(index, path)
    return kind, {**DEFAULT_SAMPLING[kind], **index.get("sampling", {})}


def _cancellable(callback: Callable[[int, int], bool | None] | None) -> Callable[..., None] | None:
    """A peer's per-step callback from the pipeline's ``callback(step, total)`` (False cancels)."""
    if callback is None:
        return None
    from mdd_core.errors import GenerationCancelled

    def on_step(step: int, total: int, *_: Any) -> None:
        if callback(step, total) is False:
            raise GenerationCancelled(f"generation cancelled at step {step} of {total}")

    return on_step
