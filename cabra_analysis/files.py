"""Writing files so that nothing is lost on a fault: every output of cabra goes through here.

A file is written to a temporary name beside its destination, flushed to disk, and renamed over
the destination only once it is whole (``os.replace`` is atomic on POSIX and Windows). A reader
therefore sees either the old file or the whole new one, never a partial one, whether the writer
is killed, runs out of disk or raises; a failed write leaves the old file as it was and no
temporary behind. A writer killed outright (SIGKILL) cannot clean up: its temporary carries its
process id, and the next write to the same file removes it once that process is gone.

Example
-------
>>> import pathlib, tempfile
>>> path = pathlib.Path(tempfile.mkdtemp()) / "numbers.txt"
>>> atomic_write_bytes(path, b"0.0053\\n")
>>> try:
...     with atomic_output(path) as tmp:
...         _ = tmp.write_bytes(b"half a fi")
...         raise OSError("disk full")
... except OSError:
...     pass
>>> path.read_bytes(), sorted(p.name for p in path.parent.iterdir())
(b'0.0053\\n', ['numbers.txt'])
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from glob import escape as glob_escape
from pathlib import Path
from typing import Any, Callable, Iterator

__all__ = ["atomic_output", "atomic_write_bytes", "atomic_write_text", "checksum_matches", "sha256_file", "write_with_checksum"]


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path to write ``path``'s new content to; on a clean exit it replaces ``path``.

    The temporary file sits in ``path``'s folder (created if needed), so the final rename never
    crosses file systems. Whatever writes it (h5netcdf, matplotlib, numpy, plain ``open``) may
    create it anew. On an exception the temporary file is removed and ``path`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_orphans(path)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp")
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        with open(tmp, "rb+") as f:  # whoever wrote it may not have synced it
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; these are ordinary data files
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _remove_orphans(path: Path) -> None:
    """Remove temporaries of ``path`` left by writers that died (their process no longer exists)."""
    for tmp in path.parent.glob(f".{glob_escape(path.name)}.*.tmp"):
        pid = tmp.name[len(path.name) + 2:].split(".", 1)[0]
        if pid.isdigit() and not _alive(int(pid)):
            tmp.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a reader sees either the old file or the whole new one."""
    with atomic_output(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_write_bytes`)."""
    atomic_write_bytes(path, text.encode(encoding))


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """SHA-256 of a file's bytes, hex (read in chunks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def checksum_file(path: str | os.PathLike) -> Path:
    """Where :func:`write_with_checksum` keeps ``path``'s checksum: ``<name>.sha256`` beside it."""
    path = Path(path)
    return path.with_name(path.name + ".sha256")


def write_with_checksum(path: str | os.PathLike, save: Callable[[Path], Any]) -> None:
    """Write ``path`` through ``save(tmp)`` atomically, then its SHA-256 beside it (:func:`checksum_file`).

    The checksum goes first out of the way and comes back last, so a writer killed in between
    leaves a file without a matching checksum (refused or recomputed by the reader), never a
    damaged file that passes.
    """
    path = Path(path)
    checksum_file(path).unlink(missing_ok=True)
    with atomic_output(path) as tmp:
        save(tmp)
    atomic_write_bytes(checksum_file(path), (sha256_file(path) + "\n").encode())


def checksum_matches(path: str | os.PathLike) -> bool | None:
    """Whether ``path`` matches the checksum beside it: ``True``, ``False`` (damaged or half-replaced),
    or ``None`` when it has no checksum."""
    check = checksum_file(path)
    if not check.exists():
        return None
    return check.read_text().strip() == sha256_file(path)
