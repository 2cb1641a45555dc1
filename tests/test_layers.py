"""The package's layers, bottom to top, held by reading every module's imports.

ground      errors, registry, shapes, actions (the action codec), normalizer, chunking, files, shipped: no
            network, data or simulator code
nn          networks: the ground only
policy      the policies, their samplers, frozen acting and checkpoint loading: nn and the ground, never data
            or sim
data        robomimic files: the ground only, never nn or sim
sim         environments, experts, episodes, rollouts: the ground and data, never a policy's code
evaluation  udit eval's pipeline: everything below it
training    Lightning glue: everything below it
study       grids, the protocol, statistics, the published page: everything below it
serve       the policy server, its client and export: everything but the CLI (the client: numpy and
            ZeroMQ only)
cli         dispatches to everything

And no two modules import each other, directly or around a loop, at top level or inside a function:
a lazy import that dodges a cycle is a cycle all the same.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

GROUND = {"udit", "udit.errors", "udit.registry", "udit.shapes", "udit.actions", "udit.normalizer", "udit.chunking",
          "udit.files", "udit.shipped"}
BELOW = {"ground": set(), "nn": {"ground"}, "policy": {"ground", "nn"}, "data": {"ground"},
         "sim": {"ground", "data"}}
for _upper, _lower in [("evaluation", "sim"), ("training", "evaluation"), ("study", "training"), ("serve", "study"),
                       ("cli", "serve")]:
    BELOW[_upper] = BELOW[_lower] | {_lower} | ({"policy", "nn"} if _upper == "evaluation" else set())
ALLOWED = {name: below | {name} for name, below in BELOW.items()}


def layer(module: str) -> str:
    if module in GROUND:
        return "ground"
    if module in ("udit.policy", "udit.samplers", "udit.frozen", "udit.checkpoints"):
        return "policy"
    if module in ("udit.evaluation", "udit.cli"):
        return module.split(".")[1]
    parts = module.split(".")
    if len(parts) > 1 and parts[1] in ("nn", "data", "sim", "training", "study", "serve"):
        return parts[1]
    raise AssertionError(f"{module} belongs to no layer: add it to tests/test_layers.py")


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path, module: str, known: set[str] = frozenset()) -> set[str]:
    """Every module of the package that ``path`` imports, at top level or inside a function;
    ``from package import name`` counts as the module ``package.name`` where ``known`` has it."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            # `from udit import policy` imports a module of the root package: count it by its own name
            # (`from udit import __version__` imports the root package itself).
            found |= {f"{base}.{alias.name}" if f"{base}.{alias.name}" in known
                      or (base == "udit" and not alias.name.startswith("__")) else base
                      for alias in node.names}
    return {m for m in found if m == "udit" or m.startswith("udit.")}


def import_graph(root: Path) -> dict[str, set[str]]:
    """Each module of the tree under ``root`` -> the package's modules it imports."""
    paths = {module_name(path, root): path for path in sorted(root.rglob("*.py"))}
    return {module: imports(path, module, set(paths)) - {module} for module, path in paths.items()}


def violations(root: Path) -> list[str]:
    """``importer -> imported`` for every import that points to a layer the importer may not use."""
    return [f"{module} ({layer(module)}) -> {imported} ({layer(imported)})"
            for module, imported_set in import_graph(root).items() for imported in sorted(imported_set)
            if layer(imported) not in ALLOWED[layer(module)]]


def cycles(root: Path) -> list[str]:
    """One ``a -> b -> ... -> a`` for each group of modules that import each other around a loop
    (a strongly connected component of the import graph, found by Tarjan's algorithm)."""
    graph = import_graph(root)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found = []

    def visit(module: str) -> None:
        index[module] = low[module] = len(index)
        stack.append(module)
        for imported in sorted(graph.get(module, ())):
            if imported not in graph:
                continue  # a package's attribute, not one of its modules
            if imported not in index:
                visit(imported)
                low[module] = min(low[module], low[imported])
            elif imported in stack:
                low[module] = min(low[module], index[imported])
        if low[module] == index[module]:
            group = []
            while not group or group[-1] != module:
                group.append(stack.pop())
            if len(group) > 1:
                found.append(" -> ".join(_loop(graph, set(group))))

    for module in sorted(graph):
        if module not in index:
            visit(module)
    return sorted(found)


def _loop(graph: dict[str, set[str]], group: set[str]) -> list[str]:
    """A shortest path around ``group`` from its first module back to it (breadth first)."""
    start = min(group)
    paths = {start: [start]}
    frontier = [start]
    while frontier:
        nxt = []
        for module in frontier:
            for imported in sorted(graph[module] & group):
                if imported == start:
                    return [*paths[module], start]
                if imported not in paths:
                    paths[imported] = [*paths[module], imported]
                    nxt.append(imported)
        frontier = nxt
    raise AssertionError(f"{group} is no loop")


def test_no_module_imports_a_layer_above_its_own() -> None:
    assert violations(SRC) == []


def test_no_two_modules_import_each_other_at_any_level() -> None:
    assert cycles(SRC) == []


def test_the_registry_names_no_module_of_the_package() -> None:
    tree = ast.parse((SRC / "udit" / "registry.py").read_text())
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    assert not [s for s in strings if s.startswith("udit.") and s != "udit.components"]
    assert imports(SRC / "udit" / "registry.py", "udit.registry") == {"udit.errors"}


@pytest.mark.parametrize("module, source, culprit", [
    ("udit/nn/bad.py", "from udit.sim.env import make_env\n", "udit.nn.bad (nn) -> udit.sim.env (sim)"),
    ("udit/data/bad.py", "def f():\n    import udit.nn.encoders\n", "udit.data.bad (data) -> udit.nn.encoders (nn)"),
    ("udit/policy.py", "from .data import robomimic\n", "udit.policy (policy) -> udit.data (data)"),
    ("udit/sim/bad.py", "from ..training.ema import EMA\n", "udit.sim.bad (sim) -> udit.training.ema (training)"),
    ("udit/registry.py", "import udit.nn\n", "udit.registry (ground) -> udit.nn (nn)"),
    ("udit/shapes.py", "from udit import policy\n", "udit.shapes (ground) -> udit.policy (policy)"),
    ("udit/training/bad.py", "from udit.serve.client import PolicyClient\n",
     "udit.training.bad (training) -> udit.serve.client (serve)"),
])
def test_the_check_fails_on_an_upward_import(module: str, source: str, culprit: str, tmp_path: Path) -> None:
    """A synthetic package tree with one deliberate upward import, at top level, in a function or relative."""
    for name in ["udit/__init__.py", "udit/errors.py", "udit/nn/__init__.py", "udit/data/__init__.py",
                 "udit/sim/__init__.py", "udit/sim/env.py", "udit/training/__init__.py", "udit/training/ema.py",
                 "udit/nn/encoders.py"]:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("from udit.errors import UditError\n" if name != "udit/errors.py" else "")
    assert violations(tmp_path) == []
    (tmp_path / module).parent.mkdir(parents=True, exist_ok=True)
    (tmp_path / module).write_text(source)
    assert violations(tmp_path) == [culprit]


@pytest.mark.parametrize("files, loop", [
    # the shape sim/env.py and sim/perturb.py had: each imports the other inside a function
    ({"udit/sim/env.py": "def build():\n    from udit.sim.perturb import parse\n",
      "udit/sim/perturb.py": "def check():\n    from udit.sim.env import build\n"},
     "udit.sim.env -> udit.sim.perturb -> udit.sim.env"),
    # three modules around a loop, one import of a module through its package
    ({"udit/study/grid.py": "import udit.study.report\n",
      "udit/study/report.py": "from udit.study import publish\n",
      "udit/study/publish.py": "from .grid import Grid\n"},
     "udit.study.grid -> udit.study.report -> udit.study.publish -> udit.study.grid"),
])
def test_the_check_fails_on_an_import_cycle_inside_a_layer(files: dict[str, str], loop: str, tmp_path: Path) -> None:
    """A synthetic tree whose one fault is a loop inside a layer: the layer check passes, the cycle check names it."""
    for name in ["udit/__init__.py", "udit/errors.py", "udit/sim/__init__.py", "udit/study/__init__.py"]:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("")
    for name, source in files.items():
        (tmp_path / name).write_text(source)
    assert violations(tmp_path) == []
    assert cycles(tmp_path) == [loop]
    (tmp_path / next(iter(files))).write_text("")  # break the loop at its first module
    assert cycles(tmp_path) == []
