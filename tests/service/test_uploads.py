"""The streamed multipart reader on its own: a client gone mid-upload and a body in many small
chunks (the API-level cases are in test_api_records.py)."""

from __future__ import annotations

import asyncio
import hashlib

import pytest
from starlette.requests import Request

from service.ingest.blobs import DirectoryBlobStore as BlobStore
from service.uploads import UploadAbandoned, receive_upload

BOUNDARY = "b0undary"


def _body(data: bytes) -> bytes:
    return (f"--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"fs\"\r\n\r\n12800\r\n"
            f"--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"x.bin\"\r\n"
            "Content-Type: application/octet-stream\r\n\r\n").encode() + data + f"\r\n--{BOUNDARY}--\r\n".encode()


def _request(messages: list[dict]) -> Request:
    queue = list(messages)

    async def receive() -> dict:
        return queue.pop(0)

    scope = {"type": "http", "method": "POST", "path": "/", "headers": [
        (b"content-type", f"multipart/form-data; boundary={BOUNDARY}".encode())]}
    return Request(scope, receive)


def test_a_body_in_small_chunks_is_staged_whole(tmp_path) -> None:
    data = bytes(range(256)) * 4000 + b"\r\n--b0undar"  # boundary-like bytes inside the file
    body = _body(data)
    chunks = [body[i:i + 997] for i in range(0, len(body), 997)]
    messages = [{"type": "http.request", "body": c, "more_body": True} for c in chunks]
    messages.append({"type": "http.request", "body": b"", "more_body": False})
    form = asyncio.run(receive_upload(_request(messages), BlobStore(tmp_path), 10_000_000))
    assert form.fields == {"fs": "12800"} and form.filename == "x.bin"
    assert form.staged.path.read_bytes() == data
    assert form.staged.digest == hashlib.sha256(data).hexdigest() and form.staged.size == len(data)


def test_a_client_gone_mid_upload_leaves_nothing(tmp_path) -> None:
    body = _body(b"\x01" * 100_000)
    messages = [{"type": "http.request", "body": body[:60_000], "more_body": True}, {"type": "http.disconnect"}]
    with pytest.raises(UploadAbandoned, match="nothing was stored"):
        asyncio.run(receive_upload(_request(messages), BlobStore(tmp_path), 10_000_000))
    assert [p for p in tmp_path.rglob("*") if p.is_file()] == []
