"""Memory is bounded: every decompression bomb and every file declaring more than it
holds answers 413 (problem+json, nothing stored) from a real ``gearwatch serve``, with the peak
resident memory (VmHWM) of the server process and of its analysis process under 512 MB; a file
of many channels is read for its vibration and tacho alone; a record that passes the header
checks but needs more memory than the analysis process's ceiling fails its own job with a 413
and the pool lives on."""

from __future__ import annotations

import gzip
import io

import httpx
import numpy as np
import pytest
import soundfile as sf

from service.ingest.readers import ReadOptions, RecordTooLarge, read_bytes
from service.monitor import Monitor
from service.records.meta import UploadMeta
from tests.security import bombs
from tests.security.procmem import analysis_processes, peak_mb, reset_peak
from tests.security.server import start_server
from tests.service.helpers import synthetic_wav

PEAK_LIMIT_MB = 512


@pytest.fixture(scope="module")
def server(tmp_path_factory, curve_cache):
    srv = start_server(tmp_path_factory.mktemp("bomb-server"), curve_cache)
    try:
        yield srv
    finally:
        srv.stop()


@pytest.mark.parametrize("bomb", list(bombs.BOMBS))
def test_bomb_answers_413_within_memory(server, bomb: str) -> None:
    build, name, form = bombs.BOMBS[bomb]
    data = build()
    before = analysis_processes(server.proc.pid)  # none before the first upload starts one
    for pid in (server.proc.pid, *before):
        reset_peak(pid)
    r = server.upload(data, name, **form)
    assert r.status_code == 413, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    assert "GEARWATCH_MAX_SAMPLES" in r.json()["detail"] or "inflates past" in r.json()["detail"]
    workers = analysis_processes(server.proc.pid)
    assert len(workers) == 1 and set(before) <= set(workers)  # the same process: it did not die
    server_mb, worker_mb = peak_mb(server.proc.pid), peak_mb(workers[0])
    assert server_mb < PEAK_LIMIT_MB and worker_mb < PEAK_LIMIT_MB, (bomb, server_mb, worker_mb)
    records = httpx.get(f"{server.url}/api/v1/assets/{server.asset_id}/records",
                        headers={"X-API-Key": server.key}).json()
    assert records["count"] == 0


def _columns_csv(rows: int, channels: int, tacho_at: int) -> bytes:
    t = np.arange(rows) / 25600.0
    cols = [np.sin(2 * np.pi * (100 + 10 * i) * t) for i in range(channels)]
    cols[tacho_at] = np.where(np.mod(t * 20, 1.0) < 0.1, 5.0, 0.0)
    return "\n".join(",".join(f"{c[k]:.4f}" for c in cols) for k in range(rows)).encode()


def _columns_npy(rows: int, channels: int, tacho_at: int) -> bytes:
    t = np.arange(rows) / 25600.0
    a = np.column_stack([np.sin(2 * np.pi * (100 + 10 * i) * t) for i in range(channels)])
    a[:, tacho_at] = np.where(np.mod(t * 20, 1.0) < 0.1, 5.0, 0.0)
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


def _columns(rows: int, channels: int, tacho_at: int) -> np.ndarray:
    return np.load(io.BytesIO(_columns_npy(rows, channels, tacho_at)))


def _columns_wav(rows: int, channels: int, tacho_at: int) -> bytes:
    buf = io.BytesIO()
    sf.write(buf, _columns(rows, channels, tacho_at), 25600, format="WAV", subtype="FLOAT")
    return buf.getvalue()


def _columns_npz(rows: int, channels: int, tacho_at: int) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, ch=_columns(rows, channels, tacho_at))
    return buf.getvalue()


def _columns_hdf5(rows: int, channels: int, tacho_at: int) -> bytes:
    import h5py

    buf = io.BytesIO()
    with h5py.File(buf, "w") as f:
        f.create_dataset("ch", data=_columns(rows, channels, tacho_at), chunks=(1000, 4), compression="gzip")
    return buf.getvalue()


@pytest.mark.parametrize("make, name", [(_columns_csv, "many.csv"), (_columns_npy, "many.npy"),
                                        (_columns_wav, "many.wav"), (_columns_npz, "many.npz"),
                                        (_columns_hdf5, "many.h5")])
def test_many_channels_over_the_budget_read_only_vibration_and_tacho(make, name: str) -> None:
    # 28 channels of 5,000 rows: 140,000 samples in all, 10,000 over the vibration and the tacho
    data = make(5000, 28, tacho_at=6)
    options = ReadOptions(fs_hz=25600, max_samples=20_000)
    rec = read_bytes(data, name, options)
    assert len(rec.channels) == 2 and rec.vibration == 0 and rec.tacho == 1
    assert rec.channels[rec.tacho].name in ("ch6", "ch[6]") and len(rec.metadata["channels_not_read"]) == 26
    whole = read_bytes(data, name, ReadOptions(fs_hz=25600))  # within the default budget: every channel
    assert len(whole.channels) == 28 and whole.tacho == 6
    np.testing.assert_array_equal(rec.vibration_signal, whole.vibration_signal)
    named = read_bytes(data, name, ReadOptions(fs_hz=25600, max_samples=20_000, vibration=whole.channels[3].name,
                                               tacho=6))
    np.testing.assert_array_equal(named.vibration_signal, whole.channels[3].data)
    with pytest.raises(RecordTooLarge, match="GEARWATCH_MAX_SAMPLES"):
        read_bytes(data, name, ReadOptions(fs_hz=25600, max_samples=9_000))


def _big_npy_gz() -> bytes:
    """120 MB of int16 (a 0.9 MB gzip), 480 MB once converted to float64: headers within a generous
    budget, but more than an analysis process of CEILING may hold."""
    n = 60_000_000
    buf = io.BytesIO()
    with gzip.GzipFile(fileobj=buf, mode="wb", compresslevel=1) as gz:
        gz.write(bombs._npy_header((n,), "<i2"))
        chunk = np.tile((1000 * np.sin(2 * np.pi * np.arange(64) / 64)).astype("<i2"), (1 << 20) // 64).tobytes()
        for _ in range(n // (1 << 20)):
            gz.write(chunk)
        gz.write(chunk[: 2 * (n % (1 << 20))])
    return buf.getvalue()


def _ceiling_monitor(settings) -> tuple[Monitor, object]:
    from service.records.documents import service_sessions
    from db.session import make_engine

    engine = make_engine(settings.database)
    return Monitor(settings.model_copy(update={"analysis_workers": 1, "max_samples": 10**9,
                                               "analysis_memory_bytes": CEILING}), service_sessions(settings, engine)), engine


@pytest.mark.slow  # a process pool of its own and a 120 MB record: ~15 s
def test_analysis_memory_ceiling_fails_one_job_and_the_pool_lives(settings, keys, asset) -> None:
    # a MemoryError in the job, answered 413; the next upload is analysed by the same pool
    monitor, engine = _ceiling_monitor(settings)
    try:
        with pytest.raises(RecordTooLarge, match="GEARWATCH_ANALYSIS_MEMORY_BYTES"):
            monitor.upload(asset["id"], _big_npy_gz(), UploadMeta(fs=25600.0, filename="big.npy.gz"))
        stored = monitor.upload(asset["id"], synthetic_wav(0.0, 0), UploadMeta(filename="ok.wav"))
        assert not stored.duplicate and stored.record.filename == "ok.wav"
    finally:
        monitor.close()
        engine.dispose()


@pytest.mark.slow  # as above, through a queue worker's job
def test_queue_worker_job_keeps_the_memory_ceiling(settings, keys, asset) -> None:
    # queued mode: the worker's job runs the same analysis processes, so the record past the ceiling
    # fails for good (an input error: no retry) and the worker's next job is analysed
    from db.models import Analysis, Record
    from service.jobs import queued
    from service.uploads import UploadForm

    monitor, engine = _ceiling_monitor(settings)
    try:
        ids = []
        for data, name in ((_big_npy_gz(), "big.npy.gz"), (synthetic_wav(0.0, 0), "ok.wav")):
            staged = monitor.blobs.stage_bytes(data, len(data) + 1)
            fields = {"fs": "25600"} if name.endswith(".npy.gz") else {}
            ids.append(queued._accept(monitor, asset["id"], UploadForm(staged, name, fields)).record.id)
        big, ok = ids
        with pytest.raises(RecordTooLarge, match="GEARWATCH_ANALYSIS_MEMORY_BYTES") as raised:
            queued.analyse_record(monitor, big)
        assert queued.is_input_error(raised.value)
        assert queued.note_failure(monitor.sessions, big, raised.value, 3, final=True)
        assert queued.analyse_record(monitor, ok) == "analysed"
        with monitor.sessions() as s:
            assert s.get(Record, big).status == "failed" and "GEARWATCH_ANALYSIS_MEMORY_BYTES" in s.get(Record, big).error
            assert s.get(Record, ok).status == "analysed"
            assert s.query(Analysis).filter(Analysis.record_id.in_(ids)).count() == 1
    finally:
        monitor.close()
        engine.dispose()


#: the address space an analysis process may take in the ceiling test: room for the interpreter,
#: its libraries (about 310 MB of address space) and the analysis of a 4 s record, not for 120 MB
#: read and converted to 480 MB
CEILING = 800_000_000
