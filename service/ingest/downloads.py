"""A record's raw file as an HTTP download, streamed from the blob store a chunk at a time: the
API's ``GET /records/{id}/raw`` and the record page's download link answer alike."""

from __future__ import annotations

from fastapi.responses import StreamingResponse

from db.models import Record

from service.ingest.blobs import BlobStore
from service.ingest.filenames import content_disposition


def raw_download(blobs: BlobStore, record: Record) -> StreamingResponse:
    """The record's bytes under its stored file name. The blob is opened first, so a missing one is
    :class:`service.ingest.blobs.BlobGone` (a 410) before any byte; the caller checks the raw-file
    retention (:func:`service.records.reanalyse.check_raw`) before."""
    return StreamingResponse(blobs.chunks(record.blob), media_type="application/octet-stream",
                             headers={"Content-Disposition": content_disposition(record.filename),
                                      "Content-Length": str(record.size_bytes),
                                      "ETag": f'"{record.content_hash}"'})
