"""Peak memory of an upload and a raw download through each blob store (streamed, one
multipart part at a time; target: under 2x the part size above the baseline).

An upload here is what the API does with one: the multipart body read from the ASGI stream in
64 KiB messages into the staging file (``service.uploads.receive_upload``), hashed, then committed
to the store; a download is the store's chunk stream, hashed as it arrives. Memory is the Python
heap traced by tracemalloc over the call, above what was allocated before it (the request body the
benchmark holds is the baseline). The S3 store talks to moto's standalone server in its own
process (tests/service/s3.py), so only the service's side is counted. Baseline in the same run: the
directory store (a rename, and a file read).

    .venv/bin/python benchmarks/bench_blob_memory.py --mib 30 --part-mib 5
"""

from __future__ import annotations

import argparse
import asyncio
import hashlib
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._results import write_section  # noqa: E402
from service.ingest.blobs import BlobStore, open_blob_store  # noqa: E402
from service.settings import Settings  # noqa: E402
from service.uploads import receive_upload  # noqa: E402
from tests.service.s3 import S3Server  # noqa: E402
from tests.service.test_blob_store import _traced_peak as traced_peak  # noqa: E402
from tests.service.test_uploads import _body, _request  # noqa: E402

MiB = 1024 * 1024



def measure(store: BlobStore, data: bytes) -> tuple[int, int]:
    body = _body(data)
    messages = [{"type": "http.request", "body": body[i:i + 65536], "more_body": True}
                for i in range(0, len(body), 65536)]
    messages.append({"type": "http.request", "body": b"", "more_body": False})
    del body
    out: dict[str, str] = {}

    def up() -> None:
        form = asyncio.run(receive_upload(_request(messages), store, 4 * len(data)))
        out["rel"] = store.commit(form.staged)

    def down() -> None:
        h = hashlib.sha256()
        for chunk in store.chunks(out["rel"]):
            h.update(chunk)
        assert h.hexdigest() == hashlib.sha256(data).hexdigest()

    return traced_peak(up), traced_peak(down)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mib", type=int, default=30, help="upload size, MiB")
    ap.add_argument("--part-mib", type=int, default=5, help="GEARWATCH_BLOB_CHUNK_BYTES in MiB (S3's minimum: 5)")
    args = ap.parse_args()
    part = args.part_mib * MiB
    data = os.urandom(args.mib * MiB)
    rows = {}
    with tempfile.TemporaryDirectory(prefix="bench-blob-memory-") as tmp:
        root = Path(tmp)
        rows["directory"] = measure(open_blob_store(Settings(data_dir=root / "dir", blob_chunk_bytes=part)), data)
        server = S3Server.start(root / "moto.log")
        try:
            os.environ.update(server.env)
            store = open_blob_store(Settings(data_dir=root / "s3", blob_url=server.url(), blob_chunk_bytes=part))
            rows["S3 (moto server)"] = measure(store, data)
        finally:
            server.stop()
    lines = [f"Command: `.venv/bin/python benchmarks/bench_blob_memory.py --mib {args.mib} --part-mib {args.part_mib}`",
             "", f"An upload of {args.mib} MiB (read from the request stream into staging, hashed, committed) and its "
             f"download, peak traced Python heap above the baseline; part size {args.part_mib} MiB; target < 2 x part "
             f"= {2 * args.part_mib} MiB.", "",
             "| blob store | upload peak, MiB | download peak, MiB | under 2 x part |", "|---|---|---|---|"]
    for label, (up, down) in rows.items():
        lines.append(f"| {label} | {up / MiB:.2f} | {down / MiB:.2f} | {'yes' if max(up, down) < 2 * part else 'NO'} |")
    write_section("Scale-out II: upload memory per blob store", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
