"""One writer per training folder: ``train`` holds ``OUT/.train.lock`` while it runs.

Two runs into the same ``--out`` would interleave their episodes in one ``monitor.csv`` and
overwrite each other's model, so the second run is refused by name. A lock left by a run that
died (its process is gone) is taken over.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from safe_envs.errors import ConfigError

LOCK_NAME = ".train.lock"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def _holder(lock: Path) -> int | None:
    try:
        return int(lock.read_text().strip() or "0")
    except (OSError, ValueError):
        return None


@contextlib.contextmanager
def training_folder_lock(out: Path) -> Iterator[Path]:
    """Hold ``out/.train.lock`` for the duration of the block; ConfigError if a live run holds it."""
    lock = Path(out) / LOCK_NAME
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            pid = _holder(lock)
            if pid and pid != os.getpid() and _alive(pid):
                raise ConfigError(f"another `train` run (pid {pid}) is writing to {out}; give this run its own --out") from None
            lock.unlink(missing_ok=True)  # stale: its run is gone
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(str(os.getpid()))
        break
    else:
        raise ConfigError(f"could not take the training lock {lock}")
    try:
        yield lock
    finally:
        lock.unlink(missing_ok=True)
