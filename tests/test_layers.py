"""The package's layers, bottom to top, held by reading every module's imports.

ground    errors, registry, shapes, actions (the action codec), normalizer, chunking: no network,
          data or simulator code
nn        networks: the ground only
policy    the policies and their samplers: nn and the ground, never data or sim
data      robomimic files: the ground only, never nn or sim
sim       environments, experts, episodes, evaluation: the ground and data, never training
training  Lightning glue: everything but serve and the CLI
serve     the policy server and its client: everything but the CLI (the client: numpy and ZeroMQ only)
cli       dispatches to everything
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

GROUND = {"udit", "udit.errors", "udit.registry", "udit.shapes", "udit.actions", "udit.normalizer", "udit.chunking"}
ALLOWED = {
    "ground": {"ground"},
    "nn": {"ground", "nn"},
    "policy": {"ground", "nn", "policy"},
    "data": {"ground", "data"},
    "sim": {"ground", "data", "sim"},
    "training": {"ground", "nn", "policy", "data", "sim", "training"},
    "serve": {"ground", "nn", "policy", "data", "sim", "training", "serve"},
    "cli": {"ground", "nn", "policy", "data", "sim", "training", "serve", "cli"},
}


def layer(module: str) -> str:
    if module in GROUND:
        return "ground"
    if module in ("udit.policy", "udit.samplers"):
        return "policy"
    if module == "udit.cli":
        return "cli"
    parts = module.split(".")
    if len(parts) > 1 and parts[1] in ("nn", "data", "sim", "training", "serve"):
        return parts[1]
    raise AssertionError(f"{module} belongs to no layer: add it to tests/test_layers.py")


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path, module: str) -> set[str]:
    """Every module of the package that ``path`` imports, at top level or inside a function."""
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
            # `from udit import policy` imports a module of the root package: count it by its own name.
            found |= {f"udit.{alias.name}" for alias in node.names} if base == "udit" else {base}
    return {m for m in found if m == "udit" or m.startswith("udit.")}


def violations(root: Path) -> list[str]:
    """``importer -> imported`` for every import that points to a layer the importer may not use."""
    bad = []
    for path in sorted(root.rglob("*.py")):
        module = module_name(path, root)
        for imported in sorted(imports(path, module)):
            if layer(imported) not in ALLOWED[layer(module)]:
                bad.append(f"{module} ({layer(module)}) -> {imported} ({layer(imported)})")
    return bad


def test_no_module_imports_a_layer_above_its_own() -> None:
    assert violations(SRC) == []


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
