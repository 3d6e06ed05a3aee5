"""``save_pretrained`` / ``from_pretrained`` for every model component, written once (diffusers' ``ModelMixin``).

A component folder holds ``config.json`` (the component's config dataclass, strict JSON) and, when it
has weights, ``model.safetensors``; both are written into a temporary folder renamed into place.
Components shape what they save through three small hooks: ``weights_to_save`` (default: the whole
``state_dict``), ``load_pretrained_weights`` (default: strict) and ``write_extra`` (files of their
own, e.g. a tokenizer), and how they are built from a folder (``build_from_config``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from mdd_core.errors import CheckpointError
from mdd_core.io import atomic_folder, load_module_state, save_tensors

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
M = TypeVar("M", bound="PretrainedMixin")


class PretrainedMixin:
    """Mixed into a component class that has a ``config`` (a ``ConfigBase`` dataclass) and usually is an
    ``nn.Module``. Subclasses set ``config_class`` and ``component_name`` (for messages)."""

    config_class: ClassVar[type]
    component_name: ClassVar[str] = "model"
    has_weights: ClassVar[bool] = True

    # -- hooks ------------------------------------------------------------------------------

    def weights_to_save(self) -> dict[str, Any]:
        return self.state_dict()

    def load_pretrained_weights(self, folder: Path) -> None:
        load_module_state(self, folder / WEIGHTS_NAME)

    def write_extra(self, folder: Path) -> None:
        """Files besides the config and the weights (none by default)."""

    @classmethod
    def build_from_config(cls: type[M], config: Any, folder: Path) -> M:
        return cls(config)

    # -- the two entry points ---------------------------------------------------------------

    def save_pretrained(self, folder: str | os.PathLike) -> Path:
        """Write the component's folder atomically; returns its path."""
        with atomic_folder(folder) as tmp:
            self.write_pretrained(tmp)
        return Path(folder)

    def write_pretrained(self, folder: Path) -> None:
        """Write the component's files into an existing folder (one being assembled atomically, e.g. a bundle)."""
        self.config.save(folder / CONFIG_NAME)
        if self.has_weights:
            save_tensors(folder / WEIGHTS_NAME, self.weights_to_save(), metadata={"format": "pt"})
        self.write_extra(folder)

    @classmethod
    def from_pretrained(cls: type[M], folder: str | os.PathLike, device: Any = "cpu") -> M:
        """Load a folder written by ``save_pretrained``; a missing or foreign folder is a ``CheckpointError``."""
        folder = Path(folder)
        if not folder.is_dir():
            raise CheckpointError(f"{folder}: {cls.component_name} folder not found")
        if not (folder / CONFIG_NAME).is_file():
            raise CheckpointError(f"{folder}: not a {cls.component_name} folder ({CONFIG_NAME} missing)")
        model = cls.build_from_config(cls.config_class.load(folder / CONFIG_NAME), folder)
        if cls.has_weights:
            model.load_pretrained_weights(folder)
        if hasattr(model, "to"):
            model = model.to(device).eval()
        return model
