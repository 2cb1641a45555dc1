"""Result files are written whole or not at all (udit.files): a kill, a full disk or a second writer
never leaves a torn file where a published one stood."""

from __future__ import annotations

import subprocess
import sys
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
