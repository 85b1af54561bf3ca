"""Every record format the ingest layer reads, and one failure test per bad input (a specific
error type whose message says what to do)."""

from __future__ import annotations

import gzip
import io

import numpy as np
import pytest
import soundfile as sf
from scipy.io import savemat

from service.ingest.readers import (
    ChannelNotFound,
    MissingParameter,
    ReadOptions,
    RecordTooLarge,
    UnreadableRecord,
    UnsupportedFormat,
    probe_file,
    read_bytes,
    read_file,
    read_record,
    reading_of,
)

FS = 8000
N = 4000
T = np.arange(N) / FS
VIB = np.sin(2 * np.pi * 300 * T) + 0.1 * np.sin(2 * np.pi * 1234 * T)
TACHO = np.where(np.mod(T * 20, 1.0) < 0.1, 5.0, 0.0)


def wav_bytes(subtype: str, channels: np.ndarray) -> bytes:
    buf = io.BytesIO()
    sf.write(buf, channels, FS, subtype=subtype, format="WAV")
    return buf.getvalue()


@pytest.mark.parametrize("subtype", ["PCM_16", "PCM_24", "PCM_32", "FLOAT", "DOUBLE"])
def test_wav_subtypes(subtype: str) -> None:
    rec = read_bytes(wav_bytes(subtype, np.column_stack([0.5 * VIB, TACHO / 10])), "r.wav")
    assert rec.fs_hz == FS and rec.vibration == 0 and rec.tacho == 1
    assert np.allclose(rec.vibration_signal, 0.5 * VIB, atol=1e-3)


def test_csv_variants() -> None:
    header_time = "time_s,acc,tacho\n" + "\n".join(f"{t:.6f},{v:.6f},{k}" for t, v, k in zip(T, VIB, TACHO))
    rec = read_bytes(header_time.encode(), "a.csv")
    assert rec.fs_hz == FS and [c.name for c in rec.channels] == ["acc", "tacho"] and rec.tacho == 1
    plain = "\n".join(f"{v:.6f};{k:.1f}".replace(".", ",") for v, k in zip(VIB, TACHO))
    rec = read_bytes(plain.encode(), "b.txt", ReadOptions(fs_hz=FS))
    assert np.allclose(rec.vibration_signal, VIB, atol=1e-6)
    spaces = "\n".join(f"{v:.6f}   {2 * v:.6f}" for v in VIB)
    rec = read_bytes(spaces.encode(), "c.dat", ReadOptions(fs_hz=FS, vibration=1))
    assert np.allclose(rec.vibration_signal, 2 * VIB, atol=1e-5) and rec.candidates == (0,)


def test_npy_npz_mat_hdf5_tdms_uff_and_gzip(tmp_path) -> None:
    buf = io.BytesIO()
    np.save(buf, np.column_stack([VIB, TACHO]))
    assert read_bytes(buf.getvalue(), "x.npy", ReadOptions(fs_hz=FS)).tacho == 1
    buf = io.BytesIO()
    np.savez(buf, vibration=VIB, tacho=TACHO, fs=np.float64(FS))
    rec = read_bytes(buf.getvalue(), "x.npz")
    assert rec.fs_hz == FS and rec.channels[rec.vibration].name == "vibration"
    buf = io.BytesIO()
    savemat(buf, {"note": "x", "DE_time": VIB[:, None], "RPM": 1200.0, "fs": float(FS)})
    rec = read_bytes(buf.getvalue(), "x.mat")
    assert rec.fs_hz == FS and rec.metadata["speed_rpm"] == 1200.0

    import h5py
    path = tmp_path / "x73.mat"
    with h5py.File(path, "w", userblock_size=512) as f:
        f["acc"] = VIB
    with open(path, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, gearwatch test".ljust(128, b" "))
    rec = read_record(path, ReadOptions(fs_hz=FS))
    assert rec.metadata["format"] == "mat73" and np.allclose(rec.vibration_signal, VIB)
    h5 = tmp_path / "x.h5"
    with h5py.File(h5, "w") as f:
        f["signals/acc"] = VIB
        f.attrs["fs"] = float(FS)
    assert read_record(h5).fs_hz == FS

    from nptdms import ChannelObject, TdmsWriter
    tdms = tmp_path / "x.tdms"
    with TdmsWriter(tdms) as w:
        w.write_segment([ChannelObject("g", "acc", VIB, properties={"wf_increment": 1 / FS, "unit_string": "g"})])
    rec = read_record(tdms)
    assert rec.fs_hz == pytest.approx(FS) and np.allclose(rec.vibration_signal, VIB * 9.80665)

    import pyuff
    uff = tmp_path / "x.uff"
    pyuff.UFF(str(uff)).write_sets(pyuff.prepare_58(func_type=1, rsp_node=1, rsp_dir=1, ref_node=1, ref_dir=1,
                                                    data=VIB, x=T, id1="acc", rsp_ent_name="n", ref_ent_name="n",
                                                    abscissa_spec_data_type=17, ordinate_spec_data_type=12,
                                                    orddenom_spec_data_type=0, z_axis_spec_data_type=0),
                                   mode="overwrite")
    rec = read_record(uff)
    assert rec.fs_hz == pytest.approx(FS) and np.allclose(rec.vibration_signal, VIB)

    raw = wav_bytes("FLOAT", VIB)
    assert read_bytes(gzip.compress(raw), "x.wav.gz").fs_hz == FS


BAD_INPUTS = [
    (lambda: b"", UnreadableRecord, "empty"),
    (lambda: wav_bytes("PCM_16", VIB)[:60], UnreadableRecord, "truncated"),
    (lambda: b"RIFF\x00\x00\x00\x00WAVEjunkjunkjunk", UnreadableRecord, "WAV"),
    (lambda: bytes(range(256)) * 4, UnsupportedFormat, "unsupported format"),
    (lambda: b"a,b\n1,2\n3,x\n", UnreadableRecord, "not a number"),
    (lambda: b"1,2\n3,4,5\n6,7\n", UnreadableRecord, "ragged"),
    (lambda: _npy(np.array([{"a": 1}] * 20, dtype=object)), UnreadableRecord, "Python objects"),
    (lambda: _mat({"name": "no numbers here"}), UnreadableRecord, "no numeric signal"),
    (lambda: _npy(np.where(np.arange(100) == 50, np.nan, 1.0)), UnreadableRecord, "NaN"),
    (lambda: _npy(np.zeros(100)), UnreadableRecord, "flat"),
    (lambda: _npy(np.ones(1)), UnreadableRecord, "sample"),
]
#: the bad inputs only their samples show (the others, their headers or their text)
SAMPLES_ONLY = ("NaN", "flat")


@pytest.mark.parametrize("make, err, needle", BAD_INPUTS)
def test_bad_inputs(make, err, needle) -> None:
    with pytest.raises(err, match=needle):
        read_bytes(make(), "upload", ReadOptions(fs_hz=FS))


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=True)
    return buf.getvalue()


def _mat(d: dict) -> bytes:
    buf = io.BytesIO()
    savemat(buf, d)
    return buf.getvalue()


def test_missing_and_bad_fs_unknown_channel_and_gzip_bomb() -> None:
    with pytest.raises(MissingParameter, match="give fs"):
        read_bytes(_npy(VIB), "x.npy")
    with pytest.raises(MissingParameter, match="positive"):
        read_bytes(_npy(VIB), "x.npy", ReadOptions(fs_hz=-5))
    with pytest.raises(ChannelNotFound, match="not found"):
        read_bytes(b"acc,tacho\n" + b"\n".join(b"%f,0" % v for v in VIB), "x.csv", ReadOptions(fs_hz=FS, vibration="acc2"))
    with pytest.raises(ChannelNotFound, match="does not exist"):
        read_bytes(_npy(VIB), "x.npy", ReadOptions(fs_hz=FS, vibration=3))
    bomb = gzip.compress(b"0" * (8 << 20))
    with pytest.raises(RecordTooLarge, match="decompresses"):
        read_bytes(bomb, "x.csv.gz", ReadOptions(fs_hz=FS, max_bytes=1 << 20))


@pytest.mark.parametrize("make, err, needle", BAD_INPUTS)
def test_probe_refuses_what_the_headers_decide(make, err, needle) -> None:
    """A queued upload's check (probe_file) refuses as read_file does every bad input that its
    headers (or its text) show, and lets through only what its samples alone show."""
    data = make()
    if needle in SAMPLES_ONLY:
        header = probe_file(io.BytesIO(data), "upload", ReadOptions(fs_hz=FS))
        assert (header.fs_hz, header.samples, header.channels) == (FS, 100, ("ch0",))
        with pytest.raises(err, match=needle):
            read_bytes(data, "upload", ReadOptions(fs_hz=FS))
    else:
        with pytest.raises(err, match=needle):
            probe_file(io.BytesIO(data), "upload", ReadOptions(fs_hz=FS))


def _formats(tmp_path) -> dict[str, bytes]:
    """The same vibration and tacho in the formats whose headers declare their shapes, and a CSV."""
    from nptdms import ChannelObject, TdmsWriter

    two = np.column_stack([0.5 * VIB, TACHO / 10])
    out = {"r.wav": wav_bytes("PCM_24", two), "r.wav.gz": gzip.compress(wav_bytes("FLOAT", two)),
           "r.csv": ("time_s,acc,tacho\n" + "\n".join(f"{t:.6f},{v:.6f},{k}" for t, v, k in zip(T, VIB, TACHO))).encode(),
           "r.npy": _npy(np.column_stack([VIB, TACHO])), "r.mat": _mat({"acc": VIB[:, None], "fs": float(FS)})}
    buf = io.BytesIO()
    np.savez(buf, vibration=VIB, tacho=TACHO, fs=np.float64(FS))
    out["r.npz"] = buf.getvalue()
    tdms = tmp_path / "x.tdms"
    with TdmsWriter(tdms) as w:
        w.write_segment([ChannelObject("g", "acc", VIB, properties={"wf_increment": 1 / FS, "unit_string": "g"}),
                         ChannelObject("g", "tacho", TACHO, properties={"wf_increment": 1 / FS, "unit_string": "V"})])
    out["r.tdms"] = tdms.read_bytes()
    return out


@pytest.mark.parametrize("given", [{}, {"tacho": 1}, {"vibration": 0}, {"vibration": 0, "tacho": 1}, {"unit": "g"}])
def test_probe_agrees_with_the_reading(tmp_path, given) -> None:
    """What probe_file says of a good record is what read_file finds: the rate, the length, the
    channels, the roles and the reading keys it could decide without the samples (the tacho of
    unnamed channels and a unit that differs between the candidate columns it leaves open)."""
    for name, data in _formats(tmp_path).items():
        options = ReadOptions(fs_hz=FS, **given)  # the rate the files carry, or the npy's
        try:
            rec = read_file(io.BytesIO(data), name, options)
        except ChannelNotFound:  # a tacho index of a one-channel file: refused by both
            with pytest.raises(ChannelNotFound):
                probe_file(io.BytesIO(data), name, options)
            continue
        header = probe_file(io.BytesIO(data), name, options)
        names = tuple(c.name for c in rec.channels)
        assert (header.fs_hz, header.samples, header.channels) == (rec.fs_hz, rec.samples, names), name
        assert header.vibration in (None, names[rec.vibration]), name
        assert header.tacho in (None, None if rec.tacho is None else names[rec.tacho]), name
        assert header.reading.items() <= reading_of(rec).items(), name
        assert {"fs_source", "unit_source"} <= header.reading.keys() or name == "r.tdms", name
        if "tacho" in given or len(names) == 1:
            assert (header.vibration, header.tacho) == (names[rec.vibration], names[rec.tacho] if rec.tacho is not None
                                                         else None), name
