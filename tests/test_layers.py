"""The import contract: the folders are layers, and imports point one way.

    shipped  <-  tasks  <-  benchmark  <-  baselines  <-  leaderboard  <-  the command line (benchmark/cli.py)

shipped is the data (models, results, the generated page) and the one resolver that names where each
lives; tasks is the world and the envs; benchmark the protocol (agent API and registry, evaluator, metrics,
results format); baselines the agents and their training; leaderboard tables, figures, the page,
verification and reproduction. Every import counts, also those inside functions and
`importlib.import_module("...")` calls with a literal name.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = {"shipped": 0, "tasks": 1, "benchmark": 2, "baselines": 3, "leaderboard": 4}
TOP = {"factorynav.benchmark.cli": 5}  # the command line sits above every layer


def layer_of(module: str) -> int | None:
    if module in TOP:
        return TOP[module]
    parts = module.split(".")
    if len(parts) < 2 or parts[0] != "factorynav":
        return None
    return LAYERS.get(parts[1])


def imported_modules(source: str) -> list[tuple[int, str]]:
    """(line, module) for every factorynav import in the source, wherever it sits."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
            out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names if layer_of(node.module) is None]
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", None)) == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            out.append((node.lineno, node.args[0].value))
    return [(line, m) for line, m in out if m.startswith("factorynav.") or m == "factorynav"]


def violations(module: str, source: str) -> list[str]:
    own = layer_of(module)
    bad = []
    for line, target in imported_modules(source):
        theirs = layer_of(target)
        if theirs is not None and theirs > own:
            bad.append(f"{module}:{line} imports {target} (layer {theirs} above {own})")
    return bad


def _package_modules():
    for folder in LAYERS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            yield "factorynav." + ".".join(parts), path


def test_lower_layers_never_import_higher_ones():
    modules = list(_package_modules())
    assert len(modules) > 40  # the walk found the package
    bad = [v for module, path in modules for v in violations(module, path.read_text())]
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_the_checker_catches_hidden_and_dynamic_imports():
    hidden = "def f():\n    from factorynav.leaderboard import tables\n"
    dynamic = "import importlib\nimportlib.import_module('factorynav.baselines')\n"
    assert violations("factorynav.benchmark.evaluate", hidden) == [
        "factorynav.benchmark.evaluate:2 imports factorynav.leaderboard (layer 4 above 2)"]
    assert violations("factorynav.shipped", "from factorynav.tasks import episodes\n")  # data imports nothing
    assert violations("factorynav.tasks.make", dynamic)
    assert not violations("factorynav.leaderboard.tables", hidden)  # same layer
    assert not violations("factorynav.benchmark.cli", dynamic)  # the command line may import anything
