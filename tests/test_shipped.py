"""udit's configs travel with it: ``--config`` and ``udit grid`` find a shipped config by name from any
directory (a file on disk of that name still wins), ``udit configs`` lists them and copies them out
in a layout that composes as the originals do, and the built wheel carries them."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

from udit import shipped
from udit.errors import UditError
from udit.study.grid import load_grid
from udit.training.cli import UditCLI

ROOT = Path(__file__).resolve().parents[1]


def parsed(*args: str) -> dict:
    """The resolved config (without the list of config files it was read from)."""
    config = UditCLI(list(args), run=False, instantiate=False).config.as_dict()
    config.pop("config", None)
    return config


def test_a_shipped_config_is_found_by_name_from_any_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    by_name = parsed("--config", "cpu/dit.yaml")
    assert by_name == parsed("--config", str(ROOT / "configs" / "cpu" / "dit.yaml"))
    assert by_name["model"]["init_args"]["backbone"] == "dit"
    assert parsed("--config", "cpu/dit") == by_name == parsed("--config=udit://cpu/dit.yaml")
    assert load_grid("grid/pilot.yaml").path == ROOT / "configs" / "grid" / "pilot.yaml"
    assert list(tmp_path.iterdir()) == []


def test_a_grid_file_of_ones_own_names_shipped_configs_by_name(tmp_path: Path) -> None:
    """A grid written in an empty folder bases itself on udit.yaml and swaps in cpu/dit as --config
    does; a config beside the grid file still wins, and a name that is neither is one line."""
    grid = tmp_path / "mine.yaml"
    grid.write_text(yaml.safe_dump({"base": "udit.yaml", "axes": {"backbone": {
        "udit": [], "dit": ["--config", "cpu/dit"]}}, "seeds": [0]}))
    runs = load_grid(grid).runs
    shipped_base = str(ROOT / "configs" / "udit.yaml")
    assert [r.args[1:3] for r in runs] == [["--config", shipped_base]] * 2
    assert str(ROOT / "configs" / "cpu" / "dit.yaml") in next(r for r in runs if r.cell == "dit").args
    (tmp_path / "udit.yaml").write_text("model:\n  width: 24\n")
    assert load_grid(grid).runs[0].args[1:3] == ["--config", str(tmp_path / "udit.yaml")]
    grid.write_text(yaml.safe_dump({"base": "nope.yaml", "axes": {"backbone": {"udit": []}}, "seeds": [0]}))
    with pytest.raises(UditError, match=r"mine.yaml: base 'nope.yaml': no such config \(.*nope.yaml, nor a shipped "):
        load_grid(grid)


def test_a_file_on_disk_wins_and_the_prefix_always_means_the_shipped_one(tmp_path: Path,
                                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "udit.yaml").write_text("model:\n  init_args:\n    width: 24\n")
    assert parsed("--config", "udit.yaml")["model"]["init_args"]["width"] == 24
    assert parsed("--config", "udit://udit.yaml")["model"]["init_args"]["width"] == parsed(
        "--config", str(ROOT / "configs" / "udit.yaml"))["model"]["init_args"]["width"] != 24


@pytest.mark.parametrize("given", ["udit://nope.yaml", "udit://../pyproject.toml"])
def test_an_unknown_shipped_name_is_one_line(given: str, tmp_path: Path, udit_here: Callable) -> None:
    done = udit_here("fit", "--config", given, cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.splitlines() == [
        f"udit: error: {given}: no shipped config of that name (udit configs lists them)"]


def test_udit_configs_lists_every_shipped_config_with_what_it_is_for(tmp_path: Path, udit_here: Callable) -> None:
    done = udit_here("configs", cwd=tmp_path)
    assert done.returncode == 0
    lines = done.stdout.splitlines()[1:]
    on_disk = sorted(p.relative_to(ROOT / "configs").as_posix() for p in (ROOT / "configs").rglob("*.yaml"))
    assert [line.split()[0] for line in lines] == on_disk == shipped.names()
    assert all(len(line.split()) > 1 for line in lines)  # each with its first comment line
    assert next(line for line in lines if line.split()[0] == "udit.yaml").split(None, 1)[1].startswith(
        "The embedded default")


def test_copied_configs_compose_as_the_originals_and_are_never_overwritten(tmp_path: Path,
                                                                            udit_here: Callable) -> None:
    done = udit_here("configs", "copy", "cpu/dit.yaml", "grid/backbones.yaml", "--to", "mine", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    copied = sorted(p.relative_to(tmp_path / "mine").as_posix() for p in (tmp_path / "mine").rglob("*.yaml"))
    # The delta with its base, and the grid with its base and every config its cells name.
    assert copied == ["cpu/act.yaml", "cpu/dit.yaml", "cpu/dp_transformer.yaml", "cpu/dp_unet.yaml", "cpu/udit.yaml",
                      "grid/backbones.yaml", "udit.yaml"]
    original = parsed("--config", str(ROOT / "configs" / "cpu" / "dit.yaml"))
    assert parsed("--config", str(tmp_path / "mine" / "cpu" / "dit.yaml")) == original
    assert [r.cell for r in load_grid(tmp_path / "mine" / "grid" / "backbones.yaml").runs] == [
        r.cell for r in load_grid(ROOT / "configs" / "grid" / "backbones.yaml").runs]

    edited = tmp_path / "mine" / "udit.yaml"
    edited.write_text(edited.read_text() + "\n# mine\n")
    again = udit_here("configs", "copy", "cpu/dit.yaml", "--to", "mine", cwd=tmp_path)
    assert again.returncode == 2 and again.stderr.splitlines() == [
        "udit: error: mine/cpu/dit.yaml: exists (pass --overwrite to replace the 2 existing copies)"]
    assert edited.read_text().endswith("# mine\n")
    refused = udit_here("configs", "copy", "cpu/nope.yaml", "--to", "other", cwd=tmp_path)
    assert refused.returncode == 2 and not (tmp_path / "other").exists()


@pytest.mark.slow
def test_the_built_wheel_carries_the_configs_and_trains_from_an_empty_directory(lift_hdf5: Path,
                                                                                 tmp_path: Path) -> None:
    """The wheel, not this checkout: installed into a folder of its own and imported from there, it
    trains `--config udit.yaml` in a directory that holds nothing else and writes the run there."""
    dist = tmp_path / "dist"
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                            "-w", str(dist), str(ROOT)], capture_output=True, text=True, timeout=600)
    assert built.returncode == 0, built.stderr[-2000:]
    wheel = next(dist.glob("udit-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {f"udit/configs/{name}" for name in shipped.names()}
    assert expected <= names and "udit/configs/grid/backbones.yaml" in names
    target = tmp_path / "site"
    installed = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
                                str(wheel)], capture_output=True, text=True, timeout=600)
    assert installed.returncode == 0, installed.stderr[-2000:]

    empty = tmp_path / "elsewhere"
    empty.mkdir()
    env = {k: v for k, v in __import__("os").environ.items() if not k.startswith("WANDB_")}
    env.update(PYTHONPATH=str(target), WANDB_MODE="disabled")
    where = subprocess.run([sys.executable, "-c", "import udit, udit.shipped as s; print(udit.__file__, s.folder())"],
                           cwd=empty, env=env, capture_output=True, text=True, timeout=120)
    package, configs = where.stdout.split()
    assert Path(package).parent == target / "udit" and Path(configs) == target / "udit" / "configs"
    done = subprocess.run([sys.executable, "-m", "udit.cli", "fit", "--config", "udit.yaml", "--data.path",
                           str(lift_hdf5), "--trainer.max_steps", "4", "--model.width", "16", "--model.head_dim", "8",
                           "--rollout.n_episodes", "0", "--trainer.enable_progress_bar", "false"],
                          cwd=empty, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    run = empty / "runs" / "udit_lift" / "version_0"
    assert (run / "checkpoints" / "last.ckpt").is_file()
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["trainer"]["max_steps"] == 4 and saved["model"]["init_args"]["width"] == 16
    assert sorted(p.name for p in empty.iterdir()) == ["runs"]
