"""Housekeeping of the blob store: what a crash or a deleted record left behind.

It removes only (1) staging files and (2) blobs that no record references, and each only once its
modification time is older than the grace period (``GEARWATCH_HOUSEKEEPING_GRACE_S``). That makes
it safe while uploads run, also with several API processes (or hosts) on one blob store and one
database, without any lock between them:

- a staging file being written is touched by every write, and one waiting for its analysis is
  younger than the grace period unless that wait is longer than it (an hour by default);
- a blob gets the time of its commit (:meth:`BlobStore.commit` sets it before the rename, and
  refreshes the time of a file that is there already), and its record's transaction follows the
  commit at once, so a blob whose record is still in flight is never old;
- a candidate blob is first *moved aside* (an atomic rename into ``.trash``), then its time and the
  database are checked again: an upload that refreshed the time just before, or a record committed
  meanwhile, puts it back. An upload that finds it gone writes its own copy. A housekeeping run
  killed in between leaves the file in ``.trash``, and the next run puts back what is referenced
  or recent before it removes anything.

Expired upload claims (of a process killed during an analysis) are removed as well.
"""

from __future__ import annotations

import logging
import os
import re
import time
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from sqlalchemy import delete, select
from sqlalchemy.orm import Session, sessionmaker

from db.models import Record, UploadClaim

from service.ingest.blobs import BlobStore

log = logging.getLogger("gearwatch.housekeeping")

TRASH = ".trash"
_DIGEST = re.compile(r"[0-9a-f]{64}")
#: digests per database query (well under SQLite's and PostgreSQL's parameter limits)
BATCH = 500


@dataclass(frozen=True, slots=True)
class Housekept:
    """What one run removed: staging files, unreferenced blobs, their bytes, expired claims."""

    staging_removed: int
    blobs_removed: int
    bytes_freed: int
    claims_removed: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _old(path: Path, cutoff: float) -> os.stat_result | None:
    """The file's stat when it is older than ``cutoff`` (a Unix time), else None (also when gone)."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return st if st.st_mtime < cutoff else None


def _referenced(s: Session, digests: Iterable[str]) -> set[str]:
    items = list(digests)
    found: set[str] = set()
    for i in range(0, len(items), BATCH):
        found.update(s.scalars(select(Record.content_hash).where(Record.content_hash.in_(items[i:i + BATCH]))
                               .distinct()))
    return found


def _blobs(root: Path) -> Iterator[Path]:
    """The committed blobs: ``<root>/<aa>/<sha256>`` (the dot folders are not blobs)."""
    for folder in root.iterdir():
        if folder.name.startswith(".") or not folder.is_dir():
            continue
        for f in folder.iterdir():
            if _DIGEST.fullmatch(f.name) and f.name[:2] == folder.name:
                yield f


def housekeep(blobs: BlobStore, sessions: sessionmaker[Session], grace_s: float, now: float | None = None) -> Housekept:
    """Remove stale staging files, unreferenced blobs and expired upload claims (module docstring)."""
    cutoff = (time.time() if now is None else now) - grace_s
    staging = 0
    if not blobs.root.exists():
        return Housekept(0, 0, 0, _expired_claims(sessions))
    trash = blobs.root / TRASH
    trash.mkdir(exist_ok=True)
    # 1. a previous run killed after moving files aside: put back what is referenced or recent
    removed, freed = _settle(blobs, sessions, {f.name: f for f in trash.iterdir() if _DIGEST.fullmatch(f.name)},
                             cutoff)
    # 2. staging files of uploads that never finished (a crash, a killed worker)
    if blobs.staging.exists():
        for f in blobs.staging.iterdir():
            st = _old(f, cutoff)
            if st is not None and f.is_file():
                freed += _unlink(f, st)
                staging += 1
    # 3. blobs no record references: moved aside, checked again, then removed
    old = {f.name: f for f in _blobs(blobs.root) if _old(f, cutoff) is not None}
    if old:
        with sessions() as s:
            unreferenced = sorted(set(old) - _referenced(s, old))
        moved: dict[str, Path] = {}
        for name in unreferenced:
            aside = trash / name
            try:
                os.rename(old[name], aside)
            except FileNotFoundError:  # another housekeeper took it
                continue
            if _old(aside, cutoff) is None:  # an upload of the same bytes refreshed it just now
                _restore(blobs, aside)
            else:
                moved[name] = aside
        n, size = _settle(blobs, sessions, moved, cutoff)
        removed, freed = removed + n, freed + size
    out = Housekept(staging, removed, freed, _expired_claims(sessions))
    if staging or removed or out.claims_removed:
        log.info("housekeeping: %d staging file(s), %d unreferenced blob(s), %d bytes, %d expired claim(s)",
                 staging, removed, freed, out.claims_removed)
    return out


def _settle(blobs: BlobStore, sessions: sessionmaker[Session], aside: dict[str, Path], cutoff: float) -> tuple[int, int]:
    """Blobs moved aside (digest -> path): put back those a record references or an upload
    refreshed, remove the others; (removed, bytes freed)."""
    if not aside:
        return 0, 0
    with sessions() as s:
        referenced = _referenced(s, aside)
    removed = freed = 0
    for name, path in aside.items():
        st = _old(path, cutoff)
        if name in referenced or st is None:
            _restore(blobs, path)
        else:
            freed += _unlink(path, st)
            removed += 1
    return removed, freed


def _restore(blobs: BlobStore, aside: Path) -> None:
    final = blobs.root / blobs.relpath(aside.name)
    final.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.replace(aside, final)  # if an upload wrote the same bytes there meanwhile, they are equal
    except FileNotFoundError:
        pass


def _unlink(path: Path, st: os.stat_result) -> int:
    try:
        path.unlink()
    except FileNotFoundError:
        return 0
    return st.st_size


def _expired_claims(sessions: sessionmaker[Session]) -> int:
    with sessions() as s:
        n = s.execute(delete(UploadClaim).where(UploadClaim.claimed_until < datetime.now(timezone.utc))).rowcount
        s.commit()
    return int(n or 0)
