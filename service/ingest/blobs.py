"""Raw uploads as content-addressed blobs ``<aa>/<sha256>``, in a directory or in S3-compatible
object storage, chosen by ``GEARWATCH_BLOB_URL`` (:func:`open_blob_store`): one interface
(:class:`BlobStore`), two implementations (:class:`DirectoryBlobStore`, :class:`S3BlobStore`).

An upload is first *staged*: streamed into a temporary file in a local staging folder while it is
hashed (so it is never held in memory and an analysis can read it from disk). When the upload is
accepted it is *committed* before any row points to it: in a directory fsynced, renamed to its
final name and the folder fsynced; in object storage uploaded in multipart chunks of
``GEARWATCH_BLOB_CHUNK_BYTES`` (one part in memory at a time). When it is rejected the staged file
is removed. Reading streams too: a download goes out chunk by chunk, and an analysis of a stored
record reads the directory's file in place or a temporary local copy streamed from the bucket. A crash leaves at worst
an unreferenced staged or complete file, never a row without its file or a half-written file under
a final name. The same bytes are stored once. ``service.jobs.housekeeping`` removes what a crash, a deleted
record or the raw-file retention left behind, once it is older than a grace period by its
modification time (an object's ``LastModified``): so a commit gives the final blob the time of the
commit (a rename keeps the staged file's time, which can be as old as the upload's wait for an
analysis; an object already there is copied onto itself, which renews its ``LastModified``).
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO
from urllib.parse import urlsplit

from db.documents import ANALYSES, REPORTS
from service.errors import ContentTooLarge, ServiceError


if TYPE_CHECKING:
    from service.settings import Settings

STAGING = ".staging"
#: the namespaces of documents kept beside the raw files: each a folder (a key prefix) of its own,
#: which the raw files' housekeeping does not read (``service.jobs.housekeeping``)
DOCUMENT_SPACES = (ANALYSES, REPORTS)
#: a committed blob's relative path (the records' ``blob`` column): ``<aa>/<sha256>``
BLOB_REL = re.compile(r"([0-9a-f]{2})/(\1[0-9a-f]{62})")
#: bytes per read of a stored blob when it is streamed out
READ_CHUNK = 1024 * 1024


class UploadTooLarge(ContentTooLarge):
    """An upload over ``GEARWATCH_MAX_UPLOAD_BYTES``."""


class BlobGone(ServiceError):
    """A record's raw file is no longer in the blob store (removed by hand, or a store not restored
    from a backup); its stored analysis and plots remain."""

    status = 410


class BlobStoreUnavailable(ServiceError):
    """The object store did not answer, or refused (credentials, a missing bucket): the message
    says which store and what it answered."""

    status = 503


class BlobUrlError(ServiceError):
    """A ``GEARWATCH_BLOB_URL`` that names no store this service can use."""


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
class StoredBlob:
    """A committed blob as housekeeping sees it: its digest, size and modification time (Unix s)."""

    digest: str
    size: int
    mtime: float


class BlobStore(ABC):
    """Content-addressed raw files (module docstring). Staging is local to the process's host for
    both stores (``staging``); what is committed lives in the store."""

    staging: Path

    @property
    @abstractmethod
    def url(self) -> str:
        """Where the blobs live, for messages (no credentials in it)."""

    @staticmethod
    def relpath(digest: str, namespace: str = "") -> str:
        """A blob's place: ``<aa>/<sha256>`` for raw files, ``<namespace>/<aa>/<sha256>`` for the
        documents kept beside them (analysis documents, report bodies: :data:`DOCUMENT_SPACES`)."""
        return f"{namespace}/{digest[:2]}/{digest}" if namespace else f"{digest[:2]}/{digest}"

    @staticmethod
    def _checked(rel: str) -> str:
        if rel.startswith("/") or ".." in rel.split("/"):
            raise ServiceError(f"blob path {rel!r} leaves the blob store")
        return rel

    def _gone(self, rel: str) -> BlobGone:
        return BlobGone(f"the raw file {rel!r} is no longer in the blob store {self.url!r}; the record's analysis "
                        "and plots are kept")

    def open_staging(self, limit: int) -> StagingFile:
        """A new file in the staging area to write an upload into (:class:`StagingFile`)."""
        self.staging.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix="upload-", dir=self.staging)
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

    @staticmethod
    def discard(staged: Staged) -> None:
        staged.path.unlink(missing_ok=True)

    @abstractmethod
    def commit(self, staged: Staged, namespace: str = "") -> str:
        """Make a staged upload permanent (the staged file is gone afterwards); returns its
        relative path. Idempotent per content."""

    def flush(self, staged: Staged) -> None:
        """Write a staged upload's bytes through to the disk ahead of :meth:`commit` (which makes
        them durable in any case), so that its wait for the disk can run beside other work: a
        no-op where the commit sends the bytes elsewhere (object storage)."""

    def put_bytes(self, namespace: str, data: bytes) -> str:
        """Store a document of ``namespace`` (committed, so durable, before this returns); its SHA-256."""
        staged = self.stage_bytes(data, len(data))
        self.commit(staged, namespace)
        return staged.digest

    def read_bytes(self, namespace: str, digest: str) -> bytes:
        """A document of ``namespace`` in memory; :class:`BlobGone` when it is not there."""
        with self.open(self.relpath(digest, namespace)) as fh:
            return fh.read()

    @abstractmethod
    def open(self, rel: str) -> BinaryIO:
        """A stored blob as a stream (``read(n)``, ``close()``; no copy in memory); :class:`BlobGone`
        when it is not there."""

    @abstractmethod
    @contextmanager
    def local(self, rel: str) -> Iterator[Path]:
        """A local file with the blob's bytes while the block runs (the analysis reads files):
        the directory's own file, or a temporary copy streamed from the object store."""

    def chunks(self, rel: str, chunk: int = READ_CHUNK) -> Iterator[bytes]:
        """The blob's bytes, ``chunk`` at a time (opened at once: :class:`BlobGone` before the first)."""
        fh = self.open(rel)

        def gen() -> Iterator[bytes]:
            try:
                while data := fh.read(chunk):
                    yield data
            finally:
                fh.close()

        return gen()

    @abstractmethod
    def exists(self, rel: str) -> bool:
        """Whether the blob is stored."""


class DirectoryBlobStore(BlobStore):
    """Blobs as files ``<root>/<aa>/<sha256>`` of a local or shared directory; staging in
    ``<root>/.staging`` (on the same file system, so a commit is a rename)."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.staging = self.root / STAGING

    def __repr__(self) -> str:
        return f"DirectoryBlobStore({str(self.root)!r})"

    @property
    def url(self) -> str:
        return str(self.root)

    def path(self, rel: str) -> Path:
        p = (self.root / self._checked(rel)).resolve()
        if self.root.resolve() not in p.parents:
            raise ServiceError(f"blob path {rel!r} leaves the blob store")
        return p

    def commit(self, staged: Staged, namespace: str = "") -> str:
        rel = self.relpath(staged.digest, namespace)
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
        self.flush(staged)  # (quick where :meth:`flush` ran already: nothing left to write)
        os.utime(staged.path)  # the grace period of housekeeping counts from the commit
        os.replace(staged.path, final)
        _fsync_dir(final.parent)
        return rel

    def flush(self, staged: Staged) -> None:
        with open(staged.path, "rb+") as fh:
            os.fsync(fh.fileno())

    def open(self, rel: str) -> BinaryIO:
        try:
            return open(self.path(rel), "rb")
        except FileNotFoundError:
            raise self._gone(rel) from None

    @contextmanager
    def local(self, rel: str) -> Iterator[Path]:
        path = self.path(rel)
        if not path.exists():  # gone; anything else there fails in the reading, as a crash (retried)
            raise self._gone(rel)
        yield path

    def exists(self, rel: str) -> bool:
        return self.path(rel).is_file()


class S3BlobStore(BlobStore):
    """Blobs as objects ``<prefix>/<aa>/<sha256>`` of an S3 bucket, through boto3: the endpoint,
    region and credentials come from boto3's usual sources (``AWS_ENDPOINT_URL``,
    ``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``, ``AWS_REGION``, profiles, instance roles).
    Uploads go in multipart parts of ``chunk_bytes``, one at a time (so an upload holds one part in
    memory at most); staging is a local folder."""

    def __init__(self, bucket: str, prefix: str, staging: Path, chunk_bytes: int, client: Any = None) -> None:
        import boto3
        from boto3.s3.transfer import TransferConfig

        self.bucket, self.prefix, self.staging = bucket, prefix.strip("/"), Path(staging)
        self.chunk_bytes = chunk_bytes
        self.client = client if client is not None else boto3.client("s3")
        # one thread: parts in flight at once are parts in memory at once
        self._transfer = TransferConfig(multipart_threshold=chunk_bytes, multipart_chunksize=chunk_bytes,
                                        use_threads=False, io_chunksize=min(chunk_bytes, 256 * 1024))

    def __repr__(self) -> str:
        return f"S3BlobStore({self.url!r})"

    @property
    def url(self) -> str:
        return f"s3://{self.bucket}/{self.prefix}" if self.prefix else f"s3://{self.bucket}"

    def key(self, rel: str) -> str:
        rel = self._checked(rel)
        return f"{self.prefix}/{rel}" if self.prefix else rel

    def _unavailable(self, exc: Exception, what: str) -> BlobStoreUnavailable:
        return BlobStoreUnavailable(f"the object store {self.url!r} failed to {what}: {exc}")

    def _call(self, what: str, fn: Any, **kw: Any) -> Any:
        from boto3.exceptions import S3UploadFailedError
        from botocore.exceptions import BotoCoreError, ClientError

        try:
            return fn(**kw)
        except ClientError as exc:
            if exc.response.get("Error", {}).get("Code") in ("404", "NoSuchKey", "NotFound"):
                raise
            raise self._unavailable(exc, what) from None
        except (BotoCoreError, S3UploadFailedError) as exc:  # the transfer manager wraps its failures
            raise self._unavailable(exc, what) from None

    def _head(self, key: str) -> dict[str, Any] | None:
        from botocore.exceptions import ClientError

        try:
            return self._call("look up a blob", self.client.head_object, Bucket=self.bucket, Key=key)
        except ClientError:  # only a 404 gets here
            return None

    def commit(self, staged: Staged, namespace: str = "") -> str:
        rel = self.relpath(staged.digest, namespace)
        key = self.key(rel)
        try:
            head = self._head(key)
            if head is not None and head["ContentLength"] == staged.size:
                # stored already: copied onto itself, which renews LastModified (housekeeping's clock)
                self._call("renew a blob", self.client.copy_object, Bucket=self.bucket, Key=key,
                           CopySource={"Bucket": self.bucket, "Key": key}, MetadataDirective="REPLACE",
                           Metadata={"sha256": staged.digest})
                return rel
            self._call("store a blob", self.client.upload_file, Filename=str(staged.path), Bucket=self.bucket,
                       Key=key, ExtraArgs={"Metadata": {"sha256": staged.digest}}, Config=self._transfer)
            return rel
        finally:
            self.discard(staged)

    def open(self, rel: str) -> BinaryIO:
        from botocore.exceptions import ClientError

        try:
            got = self._call("read a blob", self.client.get_object, Bucket=self.bucket, Key=self.key(rel))
        except ClientError:
            raise self._gone(rel) from None
        return got["Body"]

    @contextmanager
    def local(self, rel: str) -> Iterator[Path]:
        from botocore.exceptions import ClientError

        self.staging.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix="read-", dir=self.staging)
        os.close(fd)
        path = Path(tmp)
        try:
            try:
                self._call("read a blob", self.client.download_file, Bucket=self.bucket, Key=self.key(rel),
                           Filename=tmp, Config=self._transfer)
            except ClientError:
                raise self._gone(rel) from None
            yield path
        finally:
            path.unlink(missing_ok=True)

    def exists(self, rel: str) -> bool:
        return self._head(self.key(rel)) is not None

    # -- housekeeping ------------------------------------------------------------------------------
    def blobs(self, namespace: str = "") -> Iterator[StoredBlob]:
        """Every committed blob under the prefix (listed a page at a time); of ``namespace``, its documents."""
        from botocore.exceptions import BotoCoreError, ClientError

        pages = self.client.get_paginator("list_objects_v2")
        start = f"{self.prefix}/" if self.prefix else ""
        start += f"{namespace}/" if namespace else ""
        try:
            for page in pages.paginate(Bucket=self.bucket, Prefix=start):
                for obj in page.get("Contents", []):
                    rel = obj["Key"][len(start):]
                    m = BLOB_REL.fullmatch(rel)
                    if m is not None:
                        yield StoredBlob(m.group(2), int(obj["Size"]), obj["LastModified"].timestamp())
        except (BotoCoreError, ClientError) as exc:  # the run fails saying which store
            raise self._unavailable(exc, "list the blobs") from None

    def mtime(self, digest: str, namespace: str = "") -> float | None:
        """The blob's LastModified (Unix s), None when it is gone."""
        head = self._head(self.key(self.relpath(digest, namespace)))
        return None if head is None else head["LastModified"].timestamp()

    def remove(self, digest: str, namespace: str = "") -> None:
        self._call("remove a blob", self.client.delete_object, Bucket=self.bucket,
                   Key=self.key(self.relpath(digest, namespace)))


def open_blob_store(settings: Settings) -> BlobStore:
    """The blob store ``GEARWATCH_BLOB_URL`` names: a directory (a path or ``file://``; default
    ``<data dir>/blobs``) or ``s3://bucket/prefix`` (staging then in ``<data dir>/staging``)."""
    url = settings.blob_url
    if url is None:
        return DirectoryBlobStore(settings.data_dir / "blobs")
    parts = urlsplit(url)
    if parts.scheme in ("", "file"):
        return DirectoryBlobStore(Path(parts.path if parts.scheme else url))
    if parts.scheme == "s3":
        if not parts.netloc:
            raise BlobUrlError(f"GEARWATCH_BLOB_URL={url!r} names no bucket: use s3://bucket/prefix")
        return S3BlobStore(parts.netloc, parts.path, settings.data_dir / "staging", settings.blob_chunk_bytes)
    raise BlobUrlError(f"GEARWATCH_BLOB_URL={url!r}: the scheme {parts.scheme!r} is not a blob store "
                       "(a directory path, file://... or s3://bucket/prefix)")
