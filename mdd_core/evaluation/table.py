"""The protocol's results as the paper's Table 2 (Markdown) and as JSON, both written atomically.

The Markdown is rendered from the JSON dictionary, so a saved ``results.json`` renders the same table.
Values are ``mean ±interval`` (95%: 1.96·std/√n over replications); "-" where a metric does not apply
(MModality of deterministic rows).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from mdd_core.evaluation.protocol import ProtocolResult
from mdd_core.io import atomic_write_text

# (key, header) in the paper's order: Methods | R-Precision Top-1 Top-2 Top-3 | FID | MM-Dist | Diversity | MModality
COLUMNS = (("top1", "R-Precision Top-1 ↑"), ("top2", "Top-2 ↑"), ("top3", "Top-3 ↑"), ("fid", "FID ↓"),
           ("mm_dist", "MM-Dist ↓"), ("diversity", "Diversity →"), ("mmodality", "MModality ↑"))
PHYSICS_COLUMNS = (("skating_ratio", "Foot skating ratio ↓"), ("skating_distance_m", "Skating distance (m) ↓"),
                   ("floating_m", "Floating (m) ↓"), ("penetration_mean_m", "Penetration (m) ↓"),
                   ("jitter_m_s2", "Jitter (m/s²) ↓"))


def format_stat(stat: dict[str, Any] | None, digits: int = 3) -> str:
    if not stat:
        return "-"
    mean = round(stat["mean"], digits) + 0.0  # + 0.0: no "-0.000" for a rounding-error FID
    return f"{mean:.{digits}f} ±{stat['interval']:.{digits}f}"


def _table(rows: list[dict[str, Any]], columns: tuple[tuple[str, str], ...]) -> list[str]:
    lines = ["| Methods | " + " | ".join(h for _, h in columns) + " |",
             "|---|" + "---:|" * len(columns)]
    for row in rows:
        cells = [format_stat(row["metrics"].get(k)) for k, _ in columns]
        lines.append(f"| {row['name']} | " + " | ".join(cells) + " |")
    return lines


def protocol_lines(result: dict[str, Any]) -> list[str]:
    """What was measured and how: evaluator, length regime, pools, replications, Diversity, MModality, seed."""
    o = result["options"]
    pool = o["pool"]
    chance = ", ".join(f"top-{k} {min(k, pool) / pool:.3f}" for k in (1, 2, 3) if k <= pool)
    mm = ("none" if not result["mm_texts"] else
          f"{o['mm_repeats']} generations for each of {'all' if o['mm_texts'] is None else result['mm_texts']} "
          f"texts ({result['mm_texts']} per replication), {o['mm_times']} pairs")
    lines = [f"- Evaluator: {result['evaluator']}",
             f"- Length regime: {result['length_regime']}",
             f"- Data: {result['split']} split of {result['dataset']}: {result['test_items']} items, "
             f"{result['pooled_items']} in pools of {pool} per replication (shuffled, remainder dropped)",
             f"- Replications: {o['replications']}; values are mean ±95% interval (1.96·std/√n); seed {o['seed']} "
             "(streams in results.json)",
             f"- Diversity: {result['diversity_times']} pairs; MModality: {mm}",
             f"- R-precision chance level: {chance}"]
    return lines + [f"- Note: {n}" for n in result.get("notes", [])]


def markdown_table(result: ProtocolResult | dict[str, Any]) -> str:
    """Table 2's layout, then the protocol it was measured with, then physical plausibility."""
    data = result.to_dict() if isinstance(result, ProtocolResult) else result
    rows = data["rows"]
    lines = _table(rows, COLUMNS) + [""] + protocol_lines(data)
    if any("jitter_m_s2" in r["metrics"] for r in rows):
        lines += ["", "Physical plausibility (same motions; joints from the features):", ""]
        lines += _table(rows, PHYSICS_COLUMNS)
    return "\n".join(lines) + "\n"


def results_json(result: ProtocolResult | dict[str, Any]) -> str:
    data = result.to_dict() if isinstance(result, ProtocolResult) else result
    return json.dumps(data, indent=2, ensure_ascii=False) + "\n"


def write_results(out: str | os.PathLike, result: ProtocolResult) -> tuple[Path, Path]:
    """``OUT/results.json`` and ``OUT/table.md``, each through a temporary file and a rename."""
    out = Path(out)
    data = result.to_dict()
    atomic_write_text(out / "results.json", results_json(data))
    atomic_write_text(out / "table.md", markdown_table(data))
    return out / "table.md", out / "results.json"


__all__ = ["COLUMNS", "PHYSICS_COLUMNS", "format_stat", "markdown_table", "protocol_lines", "results_json",
           "write_results"]
