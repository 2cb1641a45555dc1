"""Names are names: a grid's, an axis value's and a cell's name is a plain folder name inside the grid's
root, short enough for the file names udit makes of it, or the grid is refused in one line."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

from udit.study.grid import load_grid

ROOT = Path(__file__).resolve().parents[1]


def grid_file(folder: Path, **changes) -> Path:
    spec = {"name": "tiny", "base": str(ROOT / "configs" / "udit.yaml"), "flags": ["--trainer.max_steps", "10"],
            "axes": {"seed": {"a": []}}, "seeds": [0], **changes}
    path = folder / "grid.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


@pytest.mark.parametrize("changes, message", [
    ({"axes": {"seed": {"..": []}}}, "axes.seed: value name '..' starts with '.'"),
    ({"axes": {"seed": {".": []}}}, "axes.seed: value name '.' starts with '.'"),
    ({"axes": {"seed": {"": []}}}, "axes.seed: value name may not be empty"),
    ({"axes": {"seed": {"a/b": []}}}, "axes.seed: value name 'a/b' may hold only letters, digits, '_' and '.'"),
    ({"name": ".."}, "name: the grid's name '..' starts with '.'"),
    ({"name": "."}, "name: the grid's name '.' starts with '.'"),
    ({"name": ""}, "name: the grid's name may not be empty"),
    ({"axes": {"seed": {"v" * 300: []}}}, f"axes.seed: value name '{'v' * 20}...{'v' * 8}' is 300 bytes; at most 255"),
    ({"name": "g" * 160}, f"name: the grid's name '{'g' * 20}...{'g' * 8}' is 160 bytes; at most 153"),
    ({"axes": {"a": {"x" * 200: []}, "b": {"y" * 200: []}}},
     f"cells: the cell '{'x' * 20}...{'y' * 8}' of a={'x' * 20}...{'x' * 8}, b={'y' * 20}...{'y' * 8} is 401 bytes, "
     "longer than a folder name can be (255)"),
])
def test_a_name_that_is_no_folder_name_in_the_root_is_refused_in_one_line(changes: dict, message: str,
                                                                          tmp_path: Path, udit_here: Callable) -> None:
    path = grid_file(tmp_path, **changes)
    for args in (["--dry_run"], []):
        done = udit_here("grid", str(path), *args, cwd=tmp_path)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(lines) == 1 and lines[0].startswith(f"udit: error: {path}: {message}")
    assert list(tmp_path.iterdir()) == [path]  # no run, no runs/, nothing beside the root


def test_the_longest_names_allowed_make_their_folders_and_files(tmp_path: Path) -> None:
    name, value = "g" * 153, "v" * 255
    grid = load_grid(grid_file(tmp_path, name=name, axes={"seed": {value: []}}))
    assert grid.root == Path("runs") / "grid" / name
    (tmp_path / grid.runs[0].folder).mkdir(parents=True)  # a cell folder of 255 bytes
    from udit.files import write_text

    write_text(tmp_path / f"{name}_conditions.png", "")  # the longest file --publish names after the grid
