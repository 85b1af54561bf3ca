"""Analysis documents (``db.documents``) in the blob store beside the raw files, under
``analyses/<aa>/<sha256>``, and the service's sessions that write and read them.

A document never changes (its name is its SHA-256), so the decoded documents last read are kept per
process (:data:`CACHED_DOCUMENTS`): the asset page reads its latest analysis on every request, and
from an object store that is a round trip each time otherwise.
"""

from __future__ import annotations

from functools import lru_cache

from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from db.documents import ANALYSES, Document, decode
from db.session import make_engine, session_factory
from service.ingest.blobs import BlobStore, open_blob_store
from service.settings import Settings

#: decoded documents kept per process (each some 10 to 60 kB in memory)
CACHED_DOCUMENTS = 256


class BlobDocuments:
    """The :class:`db.documents.DocumentStore` of a blob store (analysis documents and report bodies)."""

    def __init__(self, blobs: BlobStore, cached: int = CACHED_DOCUMENTS) -> None:
        self.blobs = blobs
        self._get = lru_cache(maxsize=cached)(self._read)

    def __repr__(self) -> str:
        return f"BlobDocuments({self.blobs!r})"

    def put(self, data: bytes, space: str = ANALYSES) -> str:
        return self.blobs.put_bytes(space, data)

    def get(self, digest: str, space: str = ANALYSES) -> Document:
        return self._get(digest, space)

    def _read(self, digest: str, space: str) -> Document:
        return decode(space, self.blobs.read_bytes(space, digest))


def service_sessions(settings: Settings, engine: Engine | None = None,
                     blobs: BlobStore | None = None) -> sessionmaker[Session]:
    """The service's sessions on ``settings``' database (or ``engine``), whose analyses keep their
    documents in ``settings``' blob store (or ``blobs``)."""
    engine = engine if engine is not None else make_engine(settings.database)
    return session_factory(engine, BlobDocuments(blobs if blobs is not None else open_blob_store(settings)))
