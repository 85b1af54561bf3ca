"""Raw uploads as content-addressed files: ``<root>/<aa>/<sha256>``.

An upload is first *staged*: streamed into a temporary file under ``<root>/.staging`` while it is
hashed (so it is never held in memory twice and an analysis worker can read it from disk). When the
upload is accepted it is *committed*: fsynced, renamed to its final name and the folder fsynced,
before any row points to it; when it is rejected the staged file is removed. A crash leaves at worst
an unreferenced staged or complete file, never a row without its file or a half-written file under
a final name. The same bytes are stored once. ``service.jobs.housekeeping`` removes what a crash or a
deleted record left behind, once it is older than a grace period by its modification time: so a
commit gives the final file the time of the commit (a rename keeps the staged file's time, which
can be as old as the upload's wait for an analysis).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from service.errors import ContentTooLarge, ServiceError


STAGING = ".staging"


class UploadTooLarge(ContentTooLarge):
    """An upload over ``GEARWATCH_MAX_UPLOAD_BYTES``."""


class BlobGone(ServiceError):
    """A record's raw file is no longer in the blob store (removed by hand, or a store not restored
    from a backup); its stored analysis and plots remain."""

    status = 410


@dataclass(frozen=True, slots=True)
class Staged:
    """An upload in the staging area: its temporary path, SHA-256 and size."""

    path: Path
    digest: str
    size: int


class StagingFile:
    """An upload being written into the staging area: :meth:`write` counts every chunk (any
    bytes-like object) and raises :class:`UploadTooLarge` past the limit; :meth:`done` closes it
    and hashes it as :class:`Staged`, :meth:`abort` removes it.

    The hash is taken in :meth:`done`, from the closed file (read back from the page cache), not
    chunk by chunk in :meth:`write`: the route writes the chunks on the event loop as they arrive,
    and SHA-256 of a 6 MB record there took a quarter of the event loop's time under an 8-client
    upload load, holding up every other request's response; :meth:`done` runs in a worker thread,
    where hashlib releases the interpreter lock while it hashes."""

    def __init__(self, path: Path, fh: BinaryIO, limit: int) -> None:
        self.path, self._fh, self._limit = path, fh, limit
        self.size = 0

    def write(self, chunk: bytes | memoryview) -> None:
        self.size += len(chunk)
        if self.size > self._limit:
            raise UploadTooLarge(f"the upload is over the {self._limit}-byte limit (GEARWATCH_MAX_UPLOAD_BYTES); "
                                 "split the record")
        self._fh.write(chunk)

    def done(self) -> Staged:
        """Close and hash the file (blocking: off the event loop)."""
        self._fh.close()
        with open(self.path, "rb") as fh:
            digest = hashlib.file_digest(fh, "sha256").hexdigest()
        return Staged(self.path, digest, self.size)

    def abort(self) -> None:
        self._fh.close()
        self.path.unlink(missing_ok=True)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@dataclass(frozen=True, slots=True)
class BlobStore:
    root: Path

    @property
    def staging(self) -> Path:
        return self.root / STAGING

    def relpath(self, digest: str) -> str:
        return f"{digest[:2]}/{digest}"

    def path(self, rel: str) -> Path:
        p = (self.root / rel).resolve()
        if self.root.resolve() not in p.parents:
            raise ServiceError(f"blob path {rel!r} leaves the blob store")
        return p

    def open_staging(self, limit: int) -> StagingFile:
        """A new file in the staging area to write an upload into (:class:`StagingFile`)."""
        staging = self.staging
        staging.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix="upload-", dir=staging)
        return StagingFile(Path(tmp), os.fdopen(fd, "wb"), limit)

    def stage_bytes(self, data: bytes, limit: int) -> Staged:
        """Stage an upload already in memory; :class:`UploadTooLarge` (nothing kept) beyond ``limit``."""
        out = self.open_staging(limit)
        try:
            out.write(data)
        except BaseException:
            out.abort()
            raise
        return out.done()

    def commit(self, staged: Staged) -> str:
        """Make a staged upload permanent; returns its relative path. Idempotent per content."""
        rel = self.relpath(staged.digest)
        final = self.root / rel
        try:
            if final.stat().st_size == staged.size:
                # the same bytes are stored already (perhaps unreferenced, awaiting housekeeping):
                # a fresh time keeps housekeeping off it until this upload's record is committed;
                # housekeeping re-checks the time after moving a file aside, so the two never race
                os.utime(final)
                self.discard(staged)
                return rel
        except FileNotFoundError:
            pass
        final.parent.mkdir(parents=True, exist_ok=True)
        with open(staged.path, "rb+") as fh:
            os.fsync(fh.fileno())
        os.utime(staged.path)  # the grace period of housekeeping counts from the commit
        os.replace(staged.path, final)
        _fsync_dir(final.parent)
        return rel

    @staticmethod
    def discard(staged: Staged) -> None:
        staged.path.unlink(missing_ok=True)

    def read(self, rel: str) -> bytes:
        with self.open(rel) as fh:
            return fh.read()

    def open(self, rel: str) -> BinaryIO:
        """A stored file, open for reading (readers take it as a stream: no copy in memory)."""
        try:
            return open(self.path(rel), "rb")
        except FileNotFoundError:
            raise BlobGone(f"the raw file {rel!r} is no longer in the blob store {str(self.root)!r}; the record's "
                           "analysis and plots are kept") from None
