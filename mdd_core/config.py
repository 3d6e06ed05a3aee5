"""A small config helper: dataclass <-> strict JSON (our equivalent of diffusers' ``ConfigMixin``).

Each component has one config dataclass. On disk it is a ``config.json`` holding the
fields, the class name and a format version. Unknown keys, a foreign class name or an
unsupported version are refused with an error naming the file (SPEC §9, STYLE §1).
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any, TypeVar

from mdd_core.errors import CheckpointError
from mdd_core.io import atomic_write_text, read_json

FORMAT_VERSION = 1
C = TypeVar("C", bound="ConfigBase")


def _to_jsonable(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_to_jsonable(v) for v in value]
    if isinstance(value, list):
        return [_to_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: _to_jsonable(v) for k, v in value.items()}
    return value


@dataclasses.dataclass
class ConfigBase:
    """Base of every component config. Subclasses are plain dataclasses."""

    def to_dict(self) -> dict[str, Any]:
        data = {f.name: _to_jsonable(getattr(self, f.name)) for f in dataclasses.fields(self)}
        return {"_class_name": type(self).__name__, "_format_version": FORMAT_VERSION, **data}

    @classmethod
    def from_dict(cls: type[C], data: dict[str, Any], source: str = "config") -> C:
        data = dict(data)
        name = data.pop("_class_name", cls.__name__)
        version = data.pop("_format_version", FORMAT_VERSION)
        if name != cls.__name__:
            raise CheckpointError(f"{source}: holds a {name} config, expected {cls.__name__}")
        if version != FORMAT_VERSION:
            raise CheckpointError(
                f"{source}: config format version {version} is not supported (expected {FORMAT_VERSION})"
            )
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(fields))
        if unknown:
            raise CheckpointError(f"{source}: unknown {cls.__name__} keys {unknown}")
        kwargs = {}
        for key, value in data.items():
            default = getattr(cls, key, None) if key in fields else None
            if isinstance(default, tuple) and isinstance(value, list):
                value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
            kwargs[key] = value
        try:
            return cls(**kwargs)
        except TypeError as exc:
            raise CheckpointError(f"{source}: {exc}") from None

    def save(self, path: str | os.PathLike) -> None:
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2, sort_keys=False) + "\n")

    @classmethod
    def load(cls: type[C], path: str | os.PathLike) -> C:
        return cls.from_dict(read_json(path), source=str(path))
