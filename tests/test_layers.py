"""The layers import one way (SPEC: mocap -> data -> models -> pipeline -> front ends).

Every import in ``mdd_core`` is read from the source, the lazy ones inside functions too, and mapped
to its unit (a subpackage, or a top-level module). A unit may import only units of a lower layer or
of its own layer, and no two units may import each other, directly or through others. A new unit
must be given a layer here: that is the moment to decide where it belongs.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "mdd_core"

# Lowest first. Units in one layer may import each other, never in a circle.
LAYERS: list[tuple[str, set[str]]] = [
    ("base", {"__init__", "errors", "io", "config", "pretrained", "assets", "resources", "device", "validation",
              "request", "edit_plan", "skeleton", "rotation", "kinematics", "representation"}),
    ("mocap", {"mocap"}),
    ("data", {"data"}),
    ("training", {"training"}),
    ("models", {"vq", "text", "diffusion", "export", "evaluation", "captioner"}),
    ("pipeline", {"pipeline", "peers", "timeline", "grounding", "editing"}),
    ("front ends", {"generate", "edit_cmd", "worker", "eval_cmd", "train_cmd", "convert_cmd", "cli", "__main__"}),
]
RANK = {unit: i for i, (_, units) in enumerate(LAYERS) for unit in units}


def _unit(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "mdd_core":
        return None
    return parts[1] if len(parts) > 1 else "__init__"


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_edges(root: Path = ROOT) -> dict[tuple[str, str], list[str]]:
    """(importing unit, imported unit) -> the places (file:line), over every import statement in mdd_core."""
    edges: dict[tuple[str, str], list[str]] = defaultdict(list)
    for path in sorted((root / "mdd_core").rglob("*.py")):
        module = _module_name(path, root)
        package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
        source = _unit(module)
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = package[: len(package) - node.level + 1] if node.level else []
                name = ".".join(base + ([node.module] if node.module else []))
                # "from mdd_core import x" imports the unit x when x is a module of the package
                names = [f"{name}.{a.name}" for a in node.names] if name == "mdd_core" else [name]
            else:
                continue
            for name in names:
                target = _unit(name)
                if target is not None and target != source:
                    edges[(source, target)].append(f"{path.relative_to(root)}:{node.lineno}")
    return edges


def _units_on_disk() -> set[str]:
    units = {p.stem for p in PACKAGE.glob("*.py")} | {p.parent.name for p in PACKAGE.glob("*/__init__.py")}
    return units - {"__version__"}


def test_every_unit_has_a_layer():
    missing = sorted(_units_on_disk() - set(RANK))
    assert not missing, f"give these mdd_core units a layer in tests/test_layers.py: {missing}"


def test_no_import_goes_up_a_layer():
    upward = [f"{a} ({LAYERS[RANK[a]][0]}) imports {b} ({LAYERS[RANK[b]][0]}) at {', '.join(where)}"
              for (a, b), where in sorted(import_edges().items()) if b in RANK and a in RANK and RANK[b] > RANK[a]]
    assert not upward, "\n".join(upward)


def test_no_cycle_between_units():
    graph: dict[str, set[str]] = defaultdict(set)
    for a, b in import_edges():
        graph[a].add(b)
    cycles = []
    state: dict[str, int] = {}  # 1 on the stack, 2 done

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycles.append(" -> ".join(stack[stack.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert not cycles, "import cycles between units: " + "; ".join(cycles)


def test_the_checker_sees_lazy_relative_and_package_imports(tmp_path):
    """The reader itself: an import inside a function, a relative one and ``from mdd_core import x`` all count."""
    pkg = tmp_path / "mdd_core"
    (pkg / "data").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "data" / "__init__.py").write_text("")
    lazy = "def f():\n    from ..pipeline import X\n    from mdd_core import timeline\n"
    (pkg / "data" / "corpus.py").write_text(lazy)
    (pkg / "pipeline.py").write_text("from .data import corpus\nimport numpy\n")
    assert set(import_edges(tmp_path)) == {("data", "pipeline"), ("data", "timeline"), ("pipeline", "data")}
