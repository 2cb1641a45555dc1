"""udit's own configs, shipped inside the package: found by name from any directory, listed, and
copied out.

The wheel carries the repository's ``configs/`` as ``udit/configs/`` (pyproject's force-include); an
editable install reads the checkout's ``configs/`` itself. A name is looked up only where no file of
that name exists, so a path on disk always wins; ``udit://<name>`` always means the shipped one.
Configs are read as YAML data, never run.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from udit.errors import UditError

PREFIX = "udit://"


def folder() -> Path:
    """Where the shipped configs are: the installed package's ``configs/`` (a wheel), or else the
    source checkout's (an editable install, whose package folder is ``<checkout>/src/udit``)."""
    package = Path(__file__).resolve().parent
    checkout = package.parents[1]
    if (package / "configs").is_dir():
        return package / "configs"
    if (checkout / "configs").is_dir() and (checkout / "pyproject.toml").is_file():
        return checkout / "configs"
    raise UditError(f"udit's configs are missing from {package} (a broken install: reinstall udit)")


def names() -> list[str]:
    """Every shipped config, as the name ``--config`` takes (``cpu/dit.yaml``), sorted."""
    root = folder()
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*.yaml"))


def resolve(given: str) -> str:
    """``--config``'s value as a path: itself where such a file exists, else the shipped config of that
    name (``udit.yaml``, ``cpu/dit``, ``udit://grid/ablations.yaml``); unchanged when there is none, so
    the caller's own "no such file" names what was given."""
    shipped = given.startswith(PREFIX)
    name = given.removeprefix(PREFIX)
    if not shipped and Path(given).expanduser().is_file():
        return given
    root = folder()
    for candidate in (name, f"{name}.yaml"):
        path = root / candidate
        if path.is_file() and root in path.resolve().parents:
            return str(path)
    if shipped:
        raise UditError(f"{given}: no shipped config of that name (udit configs lists them)")
    return given


def description(name: str) -> str:
    """A config's first comment line: what it is for."""
    for line in (folder() / name).read_text().splitlines():
        if line.startswith("#"):
            return line.lstrip("# ").strip()
        if line.strip():
            break
    return ""


def bases(name: str) -> list[str]:
    """``name`` and every config its ``base:`` keys name, transitively, as shipped names."""
    import yaml

    root, out, todo = folder(), [], [name]
    while todo:
        current = todo.pop()
        if current in out:
            continue
        out.append(current)
        content = yaml.safe_load((root / current).read_text())
        parents = content.get("base", []) if isinstance(content, dict) else []
        parents = [parents] if isinstance(parents, str) else parents
        for parent in [*parents, *_grid_configs(content)]:
            path = (root / current).parent / parent
            if path.is_file() and root in path.resolve().parents:
                todo.append(path.resolve().relative_to(root.resolve()).as_posix())
    return sorted(out)


def _grid_configs(content: object) -> list[str]:
    """The configs a grid file's cells add with ``--config`` (relative to the grid file)."""
    if not isinstance(content, dict) or not isinstance(content.get("axes"), dict):
        return []
    out = []
    for axis in content["axes"].values():
        for flags in (axis.values() if isinstance(axis, dict) else []):
            flags = flags if isinstance(flags, list) else []
            out += [f.split("=", 1)[1] for f in flags if isinstance(f, str) and f.startswith("--config=")]
            out += [flags[i + 1] for i, f in enumerate(flags[:-1]) if f == "--config" and isinstance(flags[i + 1], str)]
    return out


def copy_out(wanted: list[str], to: Path, overwrite: bool = False) -> list[Path]:
    """Copy shipped configs (all of them when ``wanted`` is empty) into ``to``, each with the configs it
    is a delta of, in the same relative layout, so that the copies compose as the originals do. An
    existing file is refused unless ``overwrite``; nothing is copied then."""
    known = names()
    chosen: list[str] = []
    for given in wanted or known:
        name = given.removeprefix(PREFIX)
        name = name if name in known else f"{name}.yaml"
        if name not in known:
            raise UditError(f"{given}: no shipped config of that name (udit configs lists them)")
        chosen += [n for n in bases(name) if n not in chosen]
    targets = [to / name for name in sorted(chosen)]
    existing = [t for t in targets if t.exists()]
    if existing and not overwrite:
        raise UditError(f"{existing[0]}: exists (pass --overwrite to replace the {len(existing)} existing copies)")
    root = folder()
    for target in targets:
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(root / target.relative_to(to), target)
    return targets
