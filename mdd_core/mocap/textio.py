"""Reading mocap text files, plain or xz-compressed, with any line endings."""

from __future__ import annotations

import lzma
from pathlib import Path

from mdd_core.errors import MotionFormatError


def read_text(path: str | Path) -> str:
    """Return the text of ``path``; ``*.xz`` files are decompressed transparently.

    Bytes are decoded as UTF-8, falling back to Latin-1 (CMU's AMC headers name Windows
    paths; Latin-1 never fails). Line endings are left as they are: callers use
    ``str.splitlines()``, which accepts CRLF, LF, CR and mixtures of them.
    """
    path = Path(path)
    try:
        if path.suffix == ".xz":
            with lzma.open(path, "rb") as fh:
                raw = fh.read()
        else:
            raw = path.read_bytes()
    except lzma.LZMAError as exc:
        raise MotionFormatError(str(path), f"corrupt xz data ({exc})") from None
    except EOFError:
        raise MotionFormatError(str(path), "truncated xz data") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def base_name(path: str | Path) -> str:
    """File name without ``.xz`` and without the format suffix: ``02_03.amc.xz`` -> ``02_03``."""
    name = Path(path).name
    if name.endswith(".xz"):
        name = name[:-3]
    return name.rsplit(".", 1)[0] if "." in name else name


def format_suffix(path: str | Path) -> str:
    """The format suffix, lower case, ignoring ``.xz``: ``02_03.bvh.xz`` -> ``.bvh``."""
    name = Path(path).name.lower()
    if name.endswith(".xz"):
        name = name[:-3]
    return "." + name.rsplit(".", 1)[1] if "." in name else ""
