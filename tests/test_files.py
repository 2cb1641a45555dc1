"""Result files are written whole or not at all (udit.files): a kill, a full disk or a second writer
never leaves a torn file where a published one stood."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from udit import files
from udit.files import atomic_path, read_json, write_json


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    page = tmp_path / "results.md"
    page.write_text("published")
    with pytest.raises(RuntimeError), atomic_path(page) as tmp:
        tmp.write_text("half a pa")
        raise RuntimeError("killed mid-write")
    assert page.read_text() == "published" and list(tmp_path.iterdir()) == [page]
    with atomic_path(page) as tmp:
        tmp.write_text("the new page")
    assert page.read_text() == "the new page" and list(tmp_path.iterdir()) == [page]


def test_two_writers_never_share_a_temporary_name(tmp_path: Path) -> None:
    assert files.tmp_path(tmp_path / "done.json") != files.tmp_path(tmp_path / "done.json")


def test_json_round_trips_and_a_torn_or_missing_file_reads_as_none(tmp_path: Path) -> None:
    write_json(tmp_path / "a" / "done.json", {"step": 3})
    assert read_json(tmp_path / "a" / "done.json") == {"step": 3}
    (tmp_path / "torn.json").write_text('{"step": ')
    assert read_json(tmp_path / "torn.json") is None and read_json(tmp_path / "missing.json") is None


def test_a_plot_that_does_not_fit_the_disk_leaves_the_committed_one_whole(tmp_path: Path) -> None:
    """The file-size limit stands in for a full disk (``ulimit -f``): the report's plot writer fails
    with the limit's error and the plot that stood there before is byte for byte the same."""
    plot = tmp_path / "pilot_cells.png"
    plot.write_bytes(b"\x89PNG the committed plot")
    script = f"""
import resource, signal
import numpy as np
from pathlib import Path
from udit.study.report import save_plot
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails with EFBIG instead of killing the process
resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))
noise = np.random.default_rng(0).random(20000)
save_plot(Path({str(plot)!r}), lambda ax: ax.plot(noise))
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode != 0 and "File too large" in done.stderr
    assert plot.read_bytes() == b"\x89PNG the committed plot" and list(tmp_path.iterdir()) == [plot]


def test_the_new_content_reaches_the_disk_before_the_rename_and_the_rename_after_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Without the file's fsync a power cut after the rename can leave the name on an empty file (ext4's
    delayed allocation); without the folder's, the old file can come back."""
    done: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        done.append("fsync " + Path(os.readlink(f"/proc/self/fd/{fd}")).name)
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", lambda a, b: (done.append("rename"), real_replace(a, b)))
    with atomic_path(tmp_path / "done.json") as tmp:
        tmp.write_text("{}")
    assert done == [f"fsync {tmp.name}", "rename", f"fsync {tmp_path.name}"]


def test_a_page_publish_that_does_not_fit_the_disk_leaves_the_committed_page_and_plots_whole(
        tmp_path: Path) -> None:
    """udit grid report --publish under ``ulimit -f``: the plots are rewritten first and the limit
    stops the first one; the page, its plots and CSVs are byte for byte as committed, no temporary left."""
    from test_publish import study, write_grid_csv

    from udit.study.publish import publish

    page = publish(study(tmp_path))
    folder = tmp_path / "results"
    write_grid_csv(folder, "backbones", {"udit": [0.1, 0.2, 0.3], "dit": [0.9, 0.95, 0.85]})  # new numbers
    before = {p: p.read_bytes() for p in [page, *folder.iterdir()]}
    assert max(len(b) for p, b in before.items() if p.suffix == ".png") > 20000
    script = f"""
import resource, signal
from udit.study.publish import publish
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))
publish({str(page)!r})
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode != 0 and "File too large" in done.stderr
    assert {p: p.read_bytes() for p in [page, *folder.iterdir()]} == before


def test_a_second_publisher_waits_for_the_first_to_finish_the_folder(tmp_path: Path) -> None:
    """Two processes publishing one page (udit grid report beside a udit grid --publish): the second
    says it waits and writes nothing until the first lets go of the page's folder."""
    from test_publish import study

    from udit.study.publish import page_lock

    page = study(tmp_path)
    script = f"from udit.study.publish import publish; print('wrote', publish({str(page)!r}), flush=True)"
    with page_lock(page):
        second = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
        try:
            assert second.stdout.readline() == f"waiting for another process publishing to {tmp_path / 'results'}\n"
            time.sleep(0.5)
            assert not page.exists() and second.poll() is None
        except BaseException:
            second.kill()
            raise
    assert second.stdout.readline() == f"wrote {page}\n" and second.wait(timeout=60) == 0
    assert page.is_file()


def test_the_lock_is_reentrant_in_its_thread_only(tmp_path: Path) -> None:
    import threading

    lock = tmp_path / ".lock"
    with files.exclusive(lock, "waiting"), files.exclusive(lock, "waiting"):  # a publish inside a locked merge
        def take() -> None:
            with files.exclusive(lock, "thread waits"):
                pass

        other = threading.Thread(target=take)
        other.start()
        other.join(timeout=0.5)
        assert other.is_alive()  # another thread waits as another process does
    other.join(timeout=10)
    assert not other.is_alive()
