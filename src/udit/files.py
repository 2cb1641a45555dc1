"""Files: JSON in and out, atomic writes, output-path checks, process liveness, the
cross-process lock and a signal handler for the length of a block.

Every result udit writes (JSON records, CSVs, pages, plots, checkpoints, datasets) goes through
:func:`atomic_path`: the content is written to a temporary file beside the target, flushed to the
disk and renamed over it, so a kill, a full disk or a power cut leaves the old file or the new one,
never a torn one. The temporary
name carries the host and the process, so two writers never share one and a later run can tell a
dead writer's leftover from a live one's file (:func:`remove_stale_tmps`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import signal
import socket
import threading
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import filelock

from udit.errors import UditError


def tmp_path(path: Path, keep_suffix: bool = False) -> Path:
    """A fresh temporary name beside ``path`` (the rename is then within one filesystem), ending in
    ``.tmp`` so that no listing of ``*.ckpt`` or ``*.json`` takes it for a finished file, or in
    ``.tmp`` and ``path``'s suffix for a writer that picks its format by the name alone (ffmpeg).
    Not mkstemp, whose 0600 mode the finished file would keep."""
    name = f".{path.name}.{socket.gethostname()}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"
    return path.with_name(name + (path.suffix if keep_suffix else ""))


@contextlib.contextmanager
def atomic_path(path: str | Path, keep_suffix: bool = False) -> Iterator[Path]:
    """Yield a temporary path to write ``path``'s new content to; when the block ends without an
    error it replaces ``path``, otherwise it is removed and ``path`` is left as it was. Unless
    ``keep_suffix``, the temporary name does not end in ``path``'s suffix: a writer that can be told
    its format (matplotlib, imageio's PNG) is told it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_path(path, keep_suffix)
    try:
        yield tmp
        sync(tmp)  # else a power cut after the rename can leave the new name on an empty or partial file
        os.replace(tmp, path)
        sync(path.parent)  # the rename itself, so the old file does not come back after a crash
    finally:
        tmp.unlink(missing_ok=True)


def sync(path: Path) -> None:
    """Flush ``path`` (a file, or a folder's entries) to the disk. A folder cannot be opened on
    Windows, and some filesystems refuse to sync one: there the rename is as durable as they make it."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        if path.is_dir():
            return
        raise
    try:
        os.fsync(fd)
    except OSError:
        if not path.is_dir():
            raise
    finally:
        os.close(fd)


def link_over(source: Path, target: Path) -> None:
    """Make ``target`` another name of ``source``'s file (a hard link), replacing it atomically; where
    the filesystem has no hard links, ``target`` is left as it is (a file of its own)."""
    alias = tmp_path(target)
    try:
        os.link(source, alias)
    except OSError:
        return
    os.replace(alias, target)


def link_or_copy(source: Path, target: Path) -> None:
    """``target`` as a new hard link to ``source``, or a copy where the filesystem has no hard links."""
    try:
        os.link(source, target)
    except OSError:
        shutil.copyfile(source, target)


def write_text(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def sha256(path: Path) -> str:
    """``path``'s sha256, read in 1 MB blocks: a checkpoint of gigabytes is hashed in constant memory."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(2**20):
            digest.update(block)
    return digest.hexdigest()


def read_json(path: Path) -> Any:
    """A JSON file's content, or None where it is missing, unreadable or not JSON."""
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None


def write_json(path: Path, data: dict[str, Any]) -> None:
    write_text(path, json.dumps(data, indent=2))


def remove_stale_tmps(folder: Path) -> None:
    """Remove the temporary files that writers on this host left in ``folder`` when killed; a live
    process's file is kept, and so is another host's, whose processes cannot be seen from here."""
    # The target's name and the host may both hold dots: this host's name is matched, not split off at a dot.
    ours = re.compile(rf"\..+\.{re.escape(socket.gethostname())}\.(\d+)\.[0-9a-f]{{8}}\.tmp(\.\w+)?")
    for tmp in folder.glob(".*.tmp*"):
        match = ours.fullmatch(tmp.name)
        if match and not pid_alive(match[1]):
            tmp.unlink(missing_ok=True)


def pid_alive(pid: Any) -> bool:
    """Whether process ``pid`` of this host still runs (a zombie, killed and not yet reaped, does not)."""
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, ValueError, TypeError):
        return True  # someone else's live process, or a mark udit cannot read: assume it runs
    try:
        return Path(f"/proc/{int(pid)}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def check_folder(path: Path, flag: str) -> None:
    """Refuse, before any work, an output path whose folder cannot hold a new file (made if missing)."""
    existing = next(p for p in [path.parent, *path.parent.parents] if p.exists())
    if not existing.is_dir():
        raise UditError(f"{flag} {path}: {existing} is a file, not a folder")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        probe = path.with_name(f".{path.name}.probe")
        probe.touch()
        probe.unlink()
    except OSError as e:
        raise UditError(f"{flag} {path}: cannot be written ({e.strerror or e})") from None


def check_writable(path: Path, flag: str) -> None:
    """Refuse, before any work, an output path that exists or whose folder cannot hold a new file."""
    if path.exists():
        raise UditError(f"{flag} {path}: file exists; choose another path")
    check_folder(path, flag)


@contextlib.contextmanager
def exclusive(lock_file: Path, waiting: str) -> Iterator[None]:
    """Hold an exclusive lock on ``lock_file`` across processes (filelock: ``flock`` on POSIX,
    ``msvcrt`` on Windows), printing ``waiting`` first if another process holds it. The operating
    system releases a dead holder's lock, so a killed process holds nobody up. The file is left in
    place: removing it would let a newcomer lock a fresh file while a waiter holds the old one.

    Reentrant within one thread (a page's publish inside the block that merges its CSVs): a second
    ``flock`` of the same file from the same process would wait for itself forever. Another thread
    waits as another process does."""
    key = (str(Path(lock_file).resolve()), threading.get_ident())
    if key in _held:
        _held[key] += 1
        try:
            yield
        finally:
            _held[key] -= 1
        return
    lock = filelock.FileLock(lock_file)
    try:
        lock.acquire(timeout=0)
    except filelock.Timeout:
        print(waiting, flush=True)
        lock.acquire()
    _held[key] = 1
    try:
        yield
    finally:
        del _held[key]
        lock.release()


_held: dict[tuple[str, int], int] = {}  # the locks this process holds: (lock file, thread) -> depth


@contextlib.contextmanager
def handling(signum: int, handler: Callable[[int, Any], None]) -> Iterator[None]:
    """``handler`` for ``signum`` within the block, the handler before it put back after (a caller of
    udit's main() in-process keeps its own). Off the main thread, where ``signal.signal`` raises,
    nothing is installed."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signum, handler)
    try:
        yield
    finally:
        signal.signal(signum, previous)
