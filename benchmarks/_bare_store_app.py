"""The baseline of bench_queued_upload.py: a bare endpoint that streams the same upload to disk
and hashes it, with gearwatch's own streaming form reader (:func:`service.uploads.receive_upload`:
the file part into a staging file, the SHA-256 in a worker thread), and nothing else: no key, no
form fields, no reading of the record, no database, no queue. The staged file is dropped after the
answer. Its staging folder is the blob store of ``GEARWATCH_DATA_DIR``, as the service's."""

from __future__ import annotations

from fastapi import FastAPI, Request

from service.ingest.blobs import open_blob_store
from service.settings import Settings
from service.uploads import receive_upload

settings = Settings()
blobs = open_blob_store(settings)
app = FastAPI()


@app.post("/upload", status_code=201)
async def upload(request: Request) -> dict[str, object]:
    form = await receive_upload(request, blobs, settings.max_upload_bytes)
    blobs.discard(form.staged)
    return {"sha256": form.staged.digest, "size_bytes": form.staged.size}
