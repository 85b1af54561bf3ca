"""Analysis documents (``db.documents``) in the blob store beside the raw files, under
``analyses/<aa>/<sha256>``, and the service's sessions that write and read them.

A document never changes (its name is its SHA-256), so the decoded documents last read or written
are kept per process (:data:`CACHED_DOCUMENTS`): the asset page reads its latest analysis on every
request, and from an object store that is a round trip each time otherwise; under uploads the
latest analysis is new every few seconds, and the process that stored it (the API's, in embedded
mode) keeps the document it wrote, so the next page reads nothing from the store.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from db.documents import ANALYSES, Document, decode
from db.session import make_engine, session_factory
from service.ingest.blobs import BlobStore, open_blob_store
from service.settings import Settings

#: decoded documents kept per process (each some 10 to 60 kB in memory)
CACHED_DOCUMENTS = 256


class BlobDocuments:
    """The :class:`db.documents.DocumentStore` of a blob store (analysis documents and report
    bodies), the ``cached`` documents last read or written kept decoded (0: none)."""

    def __init__(self, blobs: BlobStore, cached: int = CACHED_DOCUMENTS) -> None:
        self.blobs = blobs
        self._cached = cached
        self._kept: OrderedDict[tuple[str, str], Document] = OrderedDict()
        self._lock = threading.Lock()  # the API's request threads share the store

    def __repr__(self) -> str:
        return f"BlobDocuments({self.blobs!r})"

    def put(self, doc: Document) -> str:
        digest = self.blobs.put_bytes(doc.SPACE, doc.to_bytes())
        self._keep((digest, doc.SPACE), doc)
        return digest

    def get(self, digest: str, space: str = ANALYSES) -> Document:
        key = (digest, space)
        with self._lock:
            doc = self._kept.get(key)
            if doc is not None:
                self._kept.move_to_end(key)
                return doc
        doc = decode(space, self.blobs.read_bytes(space, digest))
        self._keep(key, doc)
        return doc

    def _keep(self, key: tuple[str, str], doc: Document) -> None:
        with self._lock:
            self._kept[key] = doc
            self._kept.move_to_end(key)
            while len(self._kept) > self._cached:
                self._kept.popitem(last=False)  # the least recently used


def service_sessions(settings: Settings, engine: Engine | None = None,
                     blobs: BlobStore | None = None) -> sessionmaker[Session]:
    """The service's sessions on ``settings``' database (or ``engine``), whose analyses keep their
    documents in ``settings``' blob store (or ``blobs``)."""
    engine = engine if engine is not None else make_engine(settings.database)
    return session_factory(engine, BlobDocuments(blobs if blobs is not None else open_blob_store(settings)))
