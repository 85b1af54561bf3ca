"""Bounded concurrency shared by every process on one data directory: a :class:`Slots` is ``n``
lock files, and holding one (an exclusive ``flock``) is holding a slot. The kernel releases the
lock when its holder's file is closed or its process dies, so a crashed API process never leaves a
slot taken, and several API processes (``uvicorn --workers``, the scheduler, the CLI) over the same
data directory share the bound. (``flock`` is per host: processes on several hosts need the
database instead.)
"""

from __future__ import annotations

import fcntl
import hashlib
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True, slots=True)
class Slots:
    """``size`` slots under ``root``; :meth:`hold` takes a free one or yields None when all are taken."""

    root: Path
    size: int

    @contextmanager
    def hold(self, group: str = "all") -> Iterator[int | None]:
        """A free slot of ``group`` (each group has ``size`` of its own) for the ``with`` block, or
        None when all are held. Group names become folder names through a hash, so any text is safe."""
        folder = self.root / hashlib.sha256(group.encode()).hexdigest()[:24]
        folder.mkdir(parents=True, exist_ok=True)
        for slot in range(self.size):
            fd = os.open(folder / f"{slot}.lock", os.O_RDWR | os.O_CREAT, 0o600)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                continue
            try:
                yield slot
            finally:
                os.close(fd)  # closing the file releases its lock
            return
        yield None
