"""True frame rates of mocap takes.

CMU's AMC files carry no rate and every cgspeed BVH header claims 120 fps, though 518 of
the 2548 takes were captured at 60 fps. The truth is a table, ``cmu/fps.tsv`` in the shared
data (tab-separated, header row, columns ``trial`` and ``fps``; further columns such as
``basis`` and ``evidence`` are ignored). :func:`resolve_fps` decides, in this order: an
explicit ``fps=``, the table's row for the file's trial id, the BVH header.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

from mdd_core.mocap.textio import base_name

_TRIAL_RE = re.compile(r"^(\d+_\d+)")
FPS_TABLE_NAME = "fps.tsv"


def trial_id(path: str | Path) -> str | None:
    """CMU trial id of a file name (``02_03.bvh.xz`` -> ``02_03``), or None if it has none."""
    m = _TRIAL_RE.match(base_name(path))
    return m.group(1) if m else None


def read_fps_table(path: str | Path) -> dict[str, float]:
    """Read a ``trial<TAB>fps<TAB>...`` table into {trial: fps}.

    Raises:
        ValueError: the file lacks the ``trial`` or ``fps`` column, or a rate is not a positive number.
    """
    path = Path(path)
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh, delimiter="\t")
        if not reader.fieldnames or "trial" not in reader.fieldnames or "fps" not in reader.fieldnames:
            raise ValueError(f"{path}: an fps table needs tab-separated columns 'trial' and 'fps'")
        table: dict[str, float] = {}
        for n, row in enumerate(reader, start=2):
            try:
                fps = float(row["fps"])
            except (TypeError, ValueError):
                raise ValueError(f"{path}:{n}: fps {row['fps']!r} is not a number") from None
            if not fps > 0:
                raise ValueError(f"{path}:{n}: fps {row['fps']!r} is not positive")
            table[row["trial"]] = fps
    return table


def find_fps_table(path: str | Path, levels: int = 4) -> Path | None:
    """The nearest ``fps.tsv`` in the folders above ``path`` (up to ``levels`` of them).

    ``cmu/bvh_daz/02/02_03.bvh.xz`` finds ``cmu/fps.tsv``.
    """
    folder = Path(path).resolve().parent
    for _ in range(levels):
        candidate = folder / FPS_TABLE_NAME
        if candidate.is_file():
            return candidate
        if folder.parent == folder:
            break
        folder = folder.parent
    return None


_TABLE_CACHE: dict[tuple[Path, int], dict[str, float]] = {}


def _table_for(path: str | Path, fps_table: str | Path | dict[str, float] | None) -> dict[str, float] | None:
    """The {trial: fps} table to use for ``path``; tables read from disk are cached by path and mtime."""
    if isinstance(fps_table, dict):
        return fps_table
    table_path = Path(fps_table) if fps_table is not None else find_fps_table(path)
    if table_path is None:
        return None
    key = (table_path.resolve(), table_path.stat().st_mtime_ns)
    if key not in _TABLE_CACHE:
        _TABLE_CACHE[key] = read_fps_table(key[0])
    return _TABLE_CACHE[key]


def resolve_fps(
    path: str | Path,
    *,
    fps: float | None = None,
    fps_table: str | Path | dict[str, float] | None = None,
    header_fps: float | None = None,
) -> tuple[float, str]:
    """The frame rate of ``path`` and where it came from (``"argument"``, ``"table"``, ``"header"``).

    ``fps_table`` is a table path, an already read {trial: fps} dict, or None to look for
    ``fps.tsv`` in the folders above the file.

    Raises:
        ValueError: ``fps`` is not positive, or no source gives a rate (an AMC file with no table entry).
    """
    if fps is not None:
        if not fps > 0:
            raise ValueError(f"fps={fps!r}: a frame rate must be positive")
        return float(fps), "argument"
    table = _table_for(path, fps_table)
    trial = trial_id(path)
    if table is not None and trial is not None and trial in table:
        return table[trial], "table"
    if header_fps is not None:
        return float(header_fps), "header"
    raise ValueError(
        f"{path}: the frame rate is unknown (AMC files carry none and trial {trial!r} is not in an fps table); "
        "pass fps= or fps_table="
    )
