"""Run folders are owned: one writer at a time.

A training run, a sweep job or any other long writer takes the folder's lock (``<folder>/.lock``,
an OS file lock through :mod:`filelock`) for as long as it writes there. A second writer is refused
at once with a message naming the folder, instead of both writing checkpoints into it and only the
last surviving. The OS releases the lock when its process ends, however it ends, so a killed run
leaves nothing to clean up. Within one process the lock is re-entrant (a training function
and the loop it calls may both take it).

Example
-------
>>> import subprocess, sys, tempfile
>>> folder = tempfile.mkdtemp()
>>> other = f"from cabra_models.persistence.run_lock import run_lock; run_lock({folder!r}, 'x').__enter__()"
>>> with run_lock(folder, "training"):
...     print(subprocess.run([sys.executable, "-c", other], capture_output=True, text=True).stderr.splitlines()[-1][:62])
cabra_models.persistence.run_lock.RunInUse: another process is
"""
from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Iterator

from filelock import FileLock, Timeout

__all__ = ["LOCK_NAME", "RunInUse", "run_lock"]

LOCK_NAME = ".lock"


class RunInUse(RuntimeError):
    """Another process holds the run folder's lock."""


@contextlib.contextmanager
def run_lock(folder: str | Path, what: str, *, wait: bool = False) -> Iterator[None]:
    """Hold ``folder``'s lock while the block runs (``what`` names the writer, for the message).

    With ``wait=False`` a held lock raises :class:`RunInUse` at once; with ``wait=True`` the call
    waits for the other writer to finish (a sweep started twice waits for the job the first one
    runs, then finds it done).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    # one lock object per file in a process (re-entrant); the wait is the acquisition's, not the
    # object's: filelock 4 (4.7 measured) refuses a second FileLock of one file built with another timeout,
    # which a sweep job (waiting) and the training it runs (not) would be
    lock = FileLock(str(folder / LOCK_NAME), thread_local=False, is_singleton=True)
    try:
        lock.acquire(timeout=-1 if wait else 0)
    except Timeout:
        raise RunInUse(f"another process is writing into this run folder: {folder} ({what}; lock "
                       f"{folder / LOCK_NAME} held). Wait for it to finish, or choose another folder") from None
    try:
        yield
    finally:
        lock.release()
