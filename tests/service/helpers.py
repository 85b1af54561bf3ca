"""Helpers of the service tests: key headers, synthetic records of the paper's gearbox, uploads."""

from __future__ import annotations

import io
import re
import tempfile
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.io import wavfile

PRESET = "paper-gb2-stage1"


def h(key: str) -> dict[str, str]:
    return {"X-API-Key": key}


@lru_cache(maxsize=64)
def synthetic_wav(depth_um: float, seed: int, duration_s: float = 4.0, fs: float = 12800.0) -> bytes:
    """A WAV record (vibration, tacho) of the paper's stage 1 at ``depth_um``, through a fixed
    unknown transfer path."""
    from service.analysis.synthetic_files import write_record
    from service.analysis.twin_views import resolve, simulate_record
    from twin.synthesis import SynthesisSpec

    ctx = resolve(PRESET)
    spec = SynthesisSpec(duration_s=duration_s, fs_hz=fs, snr_db=20.0, gain=2.5, path_seed=42, seed=seed,
                         other_mesh_orders=ctx.gearbox.other_mesh_orders(0))
    sim = simulate_record(ctx, hours=None, depth_um=depth_um, synthesis=spec)
    with tempfile.TemporaryDirectory() as tmp:
        return write_record(sim.record, Path(tmp) / "r.wav").read_bytes()


def variant(wav: bytes, seed: int, level: float = 1e-4) -> bytes:
    """The same record with a little independent noise: other bytes, the same physics."""
    fs, data = wavfile.read(io.BytesIO(wav))
    rng = np.random.default_rng(seed)
    data = data.copy()
    data[:, 0] += (level * np.std(data[:, 0]) * rng.standard_normal(data.shape[0])).astype(data.dtype)
    buf = io.BytesIO()
    wavfile.write(buf, fs, data)
    return buf.getvalue()


def upload(client, key: str, asset_id: int, data: bytes, name: str = "r.wav", **form):
    return client.post(f"/api/v1/assets/{asset_id}/records", files={"file": (name, data)},
                       data={k: str(v) for k, v in form.items()}, headers=h(key))


#: what a browser sends with a form of the test client's site (service.web.guard checks it)
ORIGIN = {"Origin": "http://testserver"}


def csrf(page_html: str) -> str:
    """The CSRF token of a dashboard page's forms."""
    found = re.search(r'name="csrf_token" value="([^"]+)"', page_html)
    assert found, "the page has no form with a CSRF token"
    return found.group(1)


def blob_files(settings) -> list:
    """Every raw file of the settings' blob store, committed or staged (not the analysis documents
    and report bodies beside them): in a directory store the files under its folder; in an S3
    store its objects and the local staging folder's files."""
    from service.ingest.blobs import DOCUMENT_SPACES, S3BlobStore, open_blob_store

    store = open_blob_store(settings)
    if isinstance(store, S3BlobStore):
        staged = [p for p in store.staging.iterdir() if p.is_file()] if store.staging.exists() else []
        return [store.relpath(b.digest) for b in store.blobs()] + staged
    root = store.root
    return ([p for p in root.rglob("*") if p.is_file() and p.relative_to(root).parts[0] not in DOCUMENT_SPACES]
            if root.exists() else [])

