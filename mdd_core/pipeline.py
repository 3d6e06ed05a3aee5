"""``MDDPipeline``: VQ-VAE + HSA text encoder + denoiser + schedule, composed as diffusers does (STYLE §1).

    pipe = MDDPipeline.from_pretrained()  # the embedded model in assets/, or a local folder
    out = pipe("a person walks forward", frames=120, samples=4, scale=2.5, steps=100, seed=0)
    out.joints  # (4, 120, 22, 3) metres, Y up

``__call__`` validates every argument first (``ValueError`` naming it), runs the text encoder once
for all prompts, draws every sample of every prompt and both guidance branches in one batch
(``sampling.sample_tokens``), decodes the tokens with the VQ-VAE, de-normalises the features with
the statistics the VQ-VAE carries and recovers the joints. The same seed gives the same result bit
for bit on the same machine and torch version (the Gumbel noise is drawn on the CPU).

On disk (SPEC §9)::

    model_index.json   components (name -> [module, class]), versions, skeleton, fps, training data
    vq_vae/            config.json, model.safetensors (weights + Mean/Std buffers)
    text_encoder/      config.json (names the frozen backbone: a package or a path), model.safetensors (HSA head)
    denoiser/          config.json, model.safetensors
    schedule/          config.json

Only the four classes below are ever instantiated: the module names in ``model_index.json`` are
checked against them, never imported from the file.
"""

from __future__ import annotations

import dataclasses
import os
import secrets
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Self

import numpy as np
import torch
from tqdm import tqdm

from mdd_core import __version__, resources
from mdd_core.diffusion.denoiser import Denoiser
from mdd_core.diffusion.sampling import sample_tokens
from mdd_core.diffusion.schedule import MaskReplaceSchedule
from mdd_core.errors import CheckpointError, GenerationCancelled
from mdd_core.io import atomic_folder, atomic_write_text, load_module_state, read_json
from mdd_core.pretrained import CONFIG_NAME, WEIGHTS_NAME
from mdd_core.representation import features_to_joints
from mdd_core.request import ModelLimits
from mdd_core.resources import DEFAULT_MODEL_DIR
from mdd_core.skeleton import get_skeleton
from mdd_core.text.hsa import HSAConfig, HSATextEncoder
from mdd_core.validation import (
    GUIDANCE_RULES,
    check_length,
    check_prompts,
    check_samples,
    check_scale,
    check_seed,
    check_steps,
    frames_from_seconds,
)
from mdd_core.vq.model import VQVAE

INDEX_NAME = "model_index.json"
INDEX_FORMAT_VERSION = 1
# component name -> (module, class): the only classes a pipeline folder may name.
COMPONENTS: dict[str, tuple[str, str]] = {
    "vq_vae": ("mdd_core.vq.model", "VQVAE"),
    "text_encoder": ("mdd_core.text.hsa", "HSATextEncoder"),
    "denoiser": ("mdd_core.diffusion.denoiser", "Denoiser"),
    "schedule": ("mdd_core.diffusion.schedule", "MaskReplaceSchedule"),
}
OUTPUT_TYPES = ("joints", "tokens")
DEFAULT_SCALE = 2.5  # the paper does not publish its s (R§7); issue 9 tunes it and stores it in model_index.json


@dataclasses.dataclass
class MDDOutput:
    """Generated motions, prompt-major: rows ``p * samples .. (p + 1) * samples - 1`` belong to prompt ``p``.

    With one length (the usual case) nothing is padded; with several, arrays are padded to the
    longest: tokens with PAD (= K + 1), features and joints with zeros.
    """

    tokens: torch.Tensor  # (S, N) long, N = frames / 4
    features: np.ndarray | None  # (S, T, D) float32, de-normalised HumanML3D features (None: output_type "tokens")
    joints: np.ndarray | None  # (S, T, J, 3) float32, metres, Y up (features_to_joints)
    lengths: np.ndarray  # (S,) int64 frames
    prompts: list[str]  # (S,) the prompt of each row
    seed: int
    fps: float

    def __len__(self) -> int:
        return len(self.lengths)

    def motion(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(features (T_i, D), joints (T_i, J, 3)) of row ``i``, cut to its length."""
        n = int(self.lengths[i])
        return self.features[i, :n], self.joints[i, :n]


# ---------------------------------------------------------------------------
# The pipeline
# ---------------------------------------------------------------------------


def frame_limits(skeleton: Any, frames_per_token: int, max_tokens: int) -> tuple[int, int]:
    """(min, max) frames a token model generates: the skeleton's range within ``max_tokens``, in whole tokens."""
    low = skeleton.min_frames + (-skeleton.min_frames) % frames_per_token
    high = min(skeleton.max_frames, max_tokens * frames_per_token)
    return low, high - high % frames_per_token


class TorchComponents:
    """``device`` and ``to`` over a pipeline's torch modules, named by ``components`` (the last one's
    parameters tell the device); shared by MDDPipeline and the peers' pipeline."""

    components: tuple[str, ...] = ()

    @property
    def device(self) -> torch.device:
        return next(getattr(self, self.components[-1]).parameters()).device

    def to(self, device: str | torch.device) -> Self:
        for name in self.components:
            getattr(self, name).to(device)
        return self


class MDDPipeline(TorchComponents):
    """Text -> motion tokens -> features -> joints. ``__call__`` is the one entry point (CLI, worker, add-on)."""

    components = ("vq_vae", "text_encoder", "denoiser")  # the torch modules (device, to)

    def __init__(self, vq_vae: VQVAE, text_encoder: HSATextEncoder, denoiser: Denoiser,
                 schedule: MaskReplaceSchedule, *, skeleton: str = "t2m", fps: float | None = None,
                 training_data: Sequence[dict[str, Any]] = (), sampling: dict[str, Any] | None = None) -> None:
        self.vq_vae, self.text_encoder, self.denoiser, self.schedule = vq_vae, text_encoder, denoiser, schedule
        self.skeleton = get_skeleton(skeleton)
        self.fps = float(self.skeleton.fps if fps is None else fps)
        self.training_data = [dict(d) for d in training_data]
        self.sampling = {"scale": DEFAULT_SCALE, "steps": schedule.num_timesteps, "guidance": "probability",
                         **(sampling or {})}
        _check_components(self)
        self.frames_per_token = vq_vae.config.frames_per_token
        self.min_frames, self.max_frames = frame_limits(self.skeleton, self.frames_per_token,
                                                        denoiser.config.max_positions)
        self._progress = {"disable": False}
        for module in (vq_vae, text_encoder, denoiser):
            module.eval()

    # -- housekeeping -----------------------------------------------------------------

    @property
    def limits(self) -> ModelLimits:
        """What this pipeline accepts (the same figures ``ModelLimits.from_model_folder`` reads from its files)."""
        return ModelLimits(fps=self.fps, frames_per_token=self.frames_per_token, min_frames=self.min_frames,
                           window_frames=self.max_frames, num_timesteps=self.schedule.num_timesteps)

    def set_progress_bar_config(self, **kwargs: Any) -> None:
        """tqdm options for the sampling bar, e.g. ``disable=True`` (diffusers' name)."""
        self._progress = dict(kwargs)

    # -- generation -------------------------------------------------------------------

    def frames_from_seconds(self, seconds: float) -> int:
        """Seconds -> frames this pipeline accepts (nearest multiple of 4; ValueError naming ``seconds``)."""
        return frames_from_seconds(seconds, self.fps, self.min_frames, self.max_frames, self.frames_per_token)

    def _lengths(self, frames: Any, seconds: Any, n_prompts: int) -> list[int]:
        if (frames is None) == (seconds is None):
            raise ValueError("give exactly one of frames and seconds")
        name, values = ("frames", frames) if seconds is None else ("seconds", seconds)
        many = isinstance(values, Sequence | np.ndarray) and not isinstance(values, str)
        values = list(values) if many else [values] * n_prompts
        if len(values) != n_prompts:
            raise ValueError(f"{name} has {len(values)} entries for {n_prompts} prompts")
        if seconds is not None:
            return [self.frames_from_seconds(v) for v in values]
        return [check_length(v, self.min_frames, self.max_frames, self.frames_per_token, name) for v in values]

    def _check_prompt_tokens(self, prompts: list[str], single: bool) -> None:
        limit = self.text_encoder.max_tokens
        counts = [len(ids) for ids in self.text_encoder.tokenizer(prompts)["input_ids"]]
        for i, n in enumerate(counts):
            if n > limit:
                where = "prompt" if single else f"prompt[{i}]"
                raise ValueError(f"{where} has {n} tokens; the text encoder accepts at most {limit}")

    def _fixed(self, fixed_tokens: Any, fixed_mask: Any, rows: int, n: int) -> tuple[torch.Tensor | None, ...]:
        if fixed_tokens is None and fixed_mask is None:
            return None, None
        if fixed_tokens is None or fixed_mask is None:
            raise ValueError("give both fixed_tokens and fixed_mask, or neither")
        out = []
        for name, value, dtype in (("fixed_tokens", fixed_tokens, torch.long), ("fixed_mask", fixed_mask, torch.bool)):
            t = torch.as_tensor(np.asarray(value) if not torch.is_tensor(value) else value).to("cpu")
            if t.ndim == 1:
                t = t.unsqueeze(0).expand(rows, -1)
            if t.shape != (rows, n):
                raise ValueError(f"{name} must have shape ({n},) or ({rows}, {n}) (tokens of {self.frames_per_token} "
                                 f"frames), got {tuple(t.shape)}")
            out.append(t.to(dtype))
        return out[0], out[1]

    def __call__(self, prompt: str | Sequence[str], frames: int | Sequence[int] | None = None, samples: int = 1,
                 scale: float | None = None, steps: int | None = None, seed: int | None = None,
                 callback: Callable[[int, int], bool | None] | None = None, fixed_tokens: Any = None,
                 fixed_mask: Any = None, *, seconds: float | Sequence[float] | None = None,
                 guidance: str | None = None, output_type: str = "joints") -> MDDOutput:
        """Generate ``samples`` motions per prompt.

        Args:
            prompt: a description, or a list of them (each gets ``samples`` rows).
            frames: the length (min..max of the skeleton, 40..196 for SMPL-22, a multiple of 4), one for
                all prompts or one per prompt. Or give ``seconds`` instead (rounded to a multiple of 4 frames).
            samples: motions per prompt, 1..64.
            scale: guidance scale s of paper eq. 8 (0 = plain conditional sampling); default: the model's.
            steps: reverse-diffusion steps 1..T (fewer skip evenly); default: the model's (T).
            seed: makes the result repeatable; None draws one (returned in ``MDDOutput.seed``).
            callback: ``callback(step, total)`` after each step (1-based); returning False cancels
                (``GenerationCancelled``).
            fixed_tokens, fixed_mask: (N,) or (S, N) tokens kept fixed (N = frames / 4): editing, in-betweening.
            guidance: "probability" (paper eq. 8) or "log" (VQ-Diffusion's rule).
            output_type: "joints" (decoded: features and joints) or "tokens" (no decoding: the timeline
                decodes all of its windows' tokens at once).
        """
        if output_type not in OUTPUT_TYPES:
            raise ValueError(f"output_type must be one of {OUTPUT_TYPES}, got {output_type!r}")
        prompts = check_prompts(prompt)
        lengths = self._lengths(frames, seconds, len(prompts))
        samples = check_samples(samples)
        scale = check_scale(self.sampling["scale"] if scale is None else scale)
        steps = check_steps(self.sampling["steps"] if steps is None else steps, self.schedule.num_timesteps)
        seed = secrets.randbits(63) if seed is None else check_seed(seed)
        guidance = self.sampling["guidance"] if guidance is None else guidance
        if guidance not in GUIDANCE_RULES:
            raise ValueError(f"guidance must be one of {GUIDANCE_RULES}, got {guidance!r}")
        if callback is not None and not callable(callback):
            raise ValueError(f"callback must be callable, got {callback!r}")
        rows = len(prompts) * samples
        row_frames = [n for n in lengths for _ in range(samples)]
        row_tokens = [n // self.frames_per_token for n in row_frames]
        fixed_tokens, fixed_mask = self._fixed(fixed_tokens, fixed_mask, rows, max(row_tokens))
        self._check_prompt_tokens(prompts, isinstance(prompt, str))

        with torch.inference_mode():
            text = self.text_encoder(prompts)  # once for every prompt
            index = torch.arange(len(prompts), device=text.states.device).repeat_interleave(samples)
            cond = type(text)(states=text.states[index], mask=text.mask[index])
            null = self.text_encoder.null(1) if scale > 0 else None
            generator = torch.Generator().manual_seed(seed)  # CPU noise: the same draws on any device
            tokens = self._sample(cond, null, row_tokens, scale, steps, generator, fixed_tokens, fixed_mask,
                                  guidance, callback)
            features = self._decode(tokens, row_frames) if output_type == "joints" else None
        return self._output(tokens, features, row_frames, [p for p in prompts for _ in range(samples)], seed)

    def _output(self, tokens: torch.Tensor, features: np.ndarray | None, row_frames: list[int],
                row_prompts: list[str], seed: int) -> MDDOutput:
        """The MDDOutput of sampled rows: joints from the decoded features (none for output_type "tokens")."""
        lengths = np.asarray(row_frames, dtype=np.int64)
        joints = None
        if features is not None:
            joints = np.zeros(features.shape[:2] + (self.skeleton.num_joints, 3), dtype=np.float32)
            for i, n in enumerate(row_frames):
                joints[i, :n] = features_to_joints(features[i, :n], self.skeleton)
        return MDDOutput(tokens=tokens.cpu(), features=features, joints=joints, lengths=lengths, prompts=row_prompts,
                         seed=seed, fps=self.fps)

    def _sample(self, cond, null, row_tokens, scale, steps, generator, fixed_tokens, fixed_mask, guidance,
                callback) -> torch.Tensor:
        bar = tqdm(total=steps, **{"unit": "step", "desc": "mdd", "leave": False, **self._progress})

        def on_step(i: int, t: int, x: torch.Tensor) -> None:
            bar.update(1)
            if callback is not None and callback(i + 1, steps) is False:
                raise GenerationCancelled(f"generation cancelled at step {i + 1} of {steps}")

        try:
            return sample_tokens(self.denoiser, self.schedule, cond, row_tokens, null=null, scale=scale,
                                 steps=steps, generator=generator, fixed_tokens=fixed_tokens, fixed_mask=fixed_mask,
                                 guidance=guidance, callback=on_step)
        finally:
            bar.close()

    def _decode(self, tokens: torch.Tensor, row_frames: list[int]) -> np.ndarray:
        lengths = torch.tensor(row_frames, dtype=torch.long)
        normalised = self.vq_vae.decode(tokens.to(self.vq_vae.mean.device), lengths)
        features = self.vq_vae.denormalize(normalised)
        valid = torch.arange(features.shape[1], device=features.device)[None, :] < lengths.to(features.device)[:, None]
        return (features * valid[..., None]).float().cpu().numpy()

    # -- disk ---------------------------------------------------------------------------

    def model_index(self) -> dict[str, Any]:
        return {
            "_class_name": type(self).__name__,
            "_format_version": INDEX_FORMAT_VERSION,
            "mdd_version": __version__,
            "components": {name: list(spec) for name, spec in COMPONENTS.items()},
            "skeleton": self.skeleton.name,
            "fps": self.fps,
            "frames_per_token": self.frames_per_token,
            "text_backbone": self.text_encoder.config.backbone,
            "training_data": self.training_data,
            "sampling": dict(self.sampling),
        }

    def save_pretrained(self, folder: str | os.PathLike) -> None:
        """Write the pipeline folder atomically (a temporary sibling renamed into place)."""
        import json

        with atomic_folder(Path(folder)) as tmp:
            self.vq_vae.save_pretrained(tmp / "vq_vae")
            self.text_encoder.save_pretrained(tmp / "text_encoder")
            self.denoiser.save_pretrained(tmp / "denoiser")
            self.schedule.save_pretrained(tmp / "schedule")
            atomic_write_text(tmp / INDEX_NAME, json.dumps(self.model_index(), indent=2) + "\n")

    @classmethod
    def from_pretrained(cls, folder: str | os.PathLike | None = None, device: str | torch.device = "cpu", *,
                        text_backbone: str | None = None) -> MDDPipeline:
        """Load a pipeline folder (default: the embedded model, ``mdd_core.resources.DEFAULT_MODEL_DIR``).
        ``text_backbone`` replaces the backbone reference (e.g. the folder of CLIP's text tower here)."""
        if folder is None and not (DEFAULT_MODEL_DIR / INDEX_NAME).is_file():
            raise CheckpointError(resources.missing_default_model(DEFAULT_MODEL_DIR))
        folder = Path(folder) if folder is not None else DEFAULT_MODEL_DIR
        index_path = folder / INDEX_NAME
        if not folder.is_dir():
            raise CheckpointError(f"{folder}: pipeline folder not found")
        index = read_json(index_path)
        _check_index(index, index_path)
        for name in COMPONENTS:
            needed = [CONFIG_NAME] if name == "schedule" else [CONFIG_NAME, WEIGHTS_NAME]
            for file in needed:
                if not (folder / name / file).is_file():
                    raise CheckpointError(f"{folder / name / file}: file not found (a pipeline folder needs it)")
        vq_vae = VQVAE.from_pretrained(folder / "vq_vae")
        text_encoder = _load_text_encoder(folder / "text_encoder", text_backbone)
        denoiser = Denoiser.from_pretrained(folder / "denoiser")
        schedule = MaskReplaceSchedule.from_pretrained(folder / "schedule")
        try:
            pipe = cls(vq_vae, text_encoder, denoiser, schedule, skeleton=index["skeleton"], fps=index["fps"],
                       training_data=index.get("training_data", []), sampling=index.get("sampling"))
        except (ValueError, KeyError, TypeError) as exc:
            raise CheckpointError(f"{index_path}: {exc}") from None
        return pipe.to(device)


_CACHE: dict[tuple[str, str], MDDPipeline] = {}


def cached_pipeline(model: str | os.PathLike | None = None, device: str = "cpu") -> MDDPipeline:
    """The pipeline of a folder (None: the embedded default model) on a device, loaded once per process and kept:
    the worker and the add-on's in-process path share it. ValueError for a bad device, CheckpointError for a bad
    folder; the progress bar is off (front ends report progress themselves)."""
    if model is not None and not isinstance(model, str | os.PathLike):
        raise ValueError(f"model must be a folder path or None, got {model!r}")
    folder = Path(model).expanduser() if model else DEFAULT_MODEL_DIR
    dev = torch_device(device)
    key = (str(folder.resolve()), str(dev))
    if key not in _CACHE:
        if not (folder / INDEX_NAME).is_file():
            what = "the embedded default model is missing" if not model else "not a pipeline folder"
            raise CheckpointError(f"{folder / INDEX_NAME}: {what} (model_index.json not found)")
        pipe = MDDPipeline.from_pretrained(folder, device=dev)
        pipe.set_progress_bar_config(disable=True)
        _CACHE[key] = pipe
    return _CACHE[key]


def torch_device(device: Any) -> torch.device:
    """``"cpu"``, ``"cuda"`` (or ``"gpu"``), ``"cuda:N"`` as a torch device this process can use, or ValueError."""
    if not isinstance(device, str):
        raise ValueError(f"device must be 'cpu' or 'cuda', got {device!r}")
    name = "cuda" if device.lower() in ("gpu", "cuda") else device.lower()
    try:
        dev = torch.device(name)
    except (RuntimeError, ValueError):
        raise ValueError(f"device {device!r}: expected 'cpu', 'cuda' or 'cuda:N'") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r}: torch {torch.__version__} in this Python sees no CUDA GPU; use 'cpu'")
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"device {device!r}: expected 'cpu', 'cuda' or 'cuda:N'")
    return dev


def _load_text_encoder(folder: Path, backbone: str | None) -> HSATextEncoder:
    config_path = folder / CONFIG_NAME
    config = HSAConfig.load(config_path)
    if backbone is not None:
        config = dataclasses.replace(config, backbone=str(backbone))
    try:
        encoder = HSATextEncoder(config)
    except (FileNotFoundError, ValueError) as exc:
        raise CheckpointError(f"{config_path}: {exc}") from None
    load_module_state(encoder.head, folder / WEIGHTS_NAME)
    return encoder.eval()


def check_index_header(index: dict[str, Any], path: Path, class_name: str, version: int, what: str) -> None:
    """A ``model_index.json`` of ``class_name`` in format ``version``, or a CheckpointError saying it is not."""
    if index.get("_class_name") != class_name:
        raise CheckpointError(f"{path}: not {what} (_class_name {index.get('_class_name')!r})")
    if index.get("_format_version") != version:
        raise CheckpointError(f"{path}: pipeline format version {index.get('_format_version')!r} is not supported "
                              f"(expected {version})")


def _check_index(index: dict[str, Any], path: Path) -> None:
    check_index_header(index, path, MDDPipeline.__name__, INDEX_FORMAT_VERSION, "an MDD pipeline")
    components = index.get("components")
    expected = {name: list(spec) for name, spec in COMPONENTS.items()}
    if components != expected:
        raise CheckpointError(f"{path}: components must be {expected}, got {components!r}")
    for key in ("skeleton", "fps"):
        if key not in index:
            raise CheckpointError(f"{path}: missing {key!r}")
    sampling = index.get("sampling", {})
    unknown = sorted(set(sampling) - {"scale", "steps", "guidance"}) if isinstance(sampling, dict) else ["?"]
    if unknown:
        raise CheckpointError(f"{path}: unknown sampling defaults {unknown}")


def _check_components(pipe: MDDPipeline) -> None:
    """The four parts must fit together (codes, widths, timesteps, feature size)."""
    vq, text, den, sch = pipe.vq_vae.config, pipe.text_encoder.config, pipe.denoiser.config, pipe.schedule
    problems = []
    if vq.nb_code != den.num_codes or sch.num_codes != den.num_codes:
        problems.append(f"codes: VQ-VAE {vq.nb_code}, denoiser {den.num_codes}, schedule {sch.num_codes}")
    if text.output_dim != den.condition_dim:
        problems.append(f"text encoder output {text.output_dim} != denoiser condition_dim {den.condition_dim}")
    if sch.num_timesteps != den.num_timesteps:
        problems.append(f"timesteps: schedule {sch.num_timesteps}, denoiser {den.num_timesteps}")
    if vq.input_dim != pipe.skeleton.feature_dim:
        problems.append(f"VQ-VAE features are {vq.input_dim}-D, skeleton {pipe.skeleton.name} has "
                        f"{pipe.skeleton.feature_dim}")
    if not pipe.fps > 0:
        problems.append(f"fps must be positive, got {pipe.fps}")
    if problems:
        raise ValueError("pipeline components do not fit together: " + "; ".join(problems))
