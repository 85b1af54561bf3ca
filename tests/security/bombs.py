"""Hostile records, each small on the wire and built as a stream (never whole in this process's
memory): decompression bombs and files that declare more than they hold, and HDF5 files that
refer to data outside themselves. Shared by tests/security and benchmarks/bench_ingest_safety.py."""

from __future__ import annotations

import gzip
import io
import struct
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

MiB = 1 << 20


def gzip_csv(decompressed_bytes: int = 128 * MiB) -> bytes:
    """A one-column CSV of zeros, gzip-compressed: 128 MiB of text in about 130 kB."""
    line = b"0.0\n" * (MiB // 4)
    out = io.BytesIO()
    with gzip.GzipFile(fileobj=out, mode="wb", compresslevel=9) as gz:
        for _ in range(decompressed_bytes // MiB):
            gz.write(line)
    return out.getvalue()


def _npy_header(shape: tuple[int, ...], descr: str = "<f8") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def npy_declared(samples: int = 10**12) -> bytes:
    """An .npy whose header declares ``samples`` float64 samples and holds 64 bytes of them."""
    return _npy_header((samples,)) + bytes(64)


def npz_member(data_bytes: int = 400 * MiB) -> bytes:
    """An .npz whose one member inflates to ``data_bytes`` of float64 zeros (~400 kB compressed)."""
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        with z.open("vibration.npy", "w", force_zip64=True) as m:
            m.write(_npy_header((data_bytes // 8,)))
            zero = bytes(MiB)
            for _ in range(data_bytes // MiB):
                m.write(zero)
    return out.getvalue()


def npz_not_npy() -> bytes:
    """A ZIP whose member is a CSV, not an .npy array."""
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z:
        z.writestr("record.csv", "0.1\n0.2\n")
    return out.getvalue()


def mat5_zlib(data_bytes: int = 400 * MiB) -> bytes:
    """A MATLAB v5 file whose one compressed variable (a double column) inflates to ``data_bytes``."""
    n = data_bytes // 8
    name = b"acc"

    def element(mdtype: int, payload: bytes) -> bytes:
        return struct.pack("<II", mdtype, len(payload)) + payload + bytes(-len(payload) % 8)

    flags = element(6, struct.pack("<II", 6, 0))  # miUINT32: mxDOUBLE_CLASS
    dims = element(5, struct.pack("<ii", n, 1))  # miINT32
    header = flags + dims + element(1, name)  # miINT8 name
    data_tag = struct.pack("<II", 9, data_bytes)  # miDOUBLE, followed by the zeros
    matrix_tag = struct.pack("<II", 14, len(header) + len(data_tag) + data_bytes)
    comp = zlib.compressobj(1)
    body = [comp.compress(matrix_tag + header + data_tag)]
    zero = bytes(MiB)
    for _ in range(data_bytes // MiB):
        body.append(comp.compress(zero))
    body.append(comp.flush())
    compressed = b"".join(body)
    text = b"MATLAB 5.0 MAT-file, gearwatch security test".ljust(116, b" ")
    return text + bytes(8) + struct.pack("<H", 0x0100) + b"IM" + struct.pack("<II", 15, len(compressed)) + compressed


def _hdf5(build: Callable[[object], None], userblock: bool = False) -> bytes:
    import h5py

    buf = io.BytesIO()
    with h5py.File(buf, "w", userblock_size=512 if userblock else 0) as f:
        build(f)
    data = bytearray(buf.getvalue())
    if userblock:
        data[:128] = b"MATLAB 7.3 MAT-file, gearwatch security test".ljust(128, b" ")
    return bytes(data)


def hdf5_declared(samples: int = 10**10) -> bytes:
    """A 1.5 kB HDF5 file declaring an 80 GB dataset (chunked, no chunk written)."""
    return _hdf5(lambda f: f.create_dataset("acc", shape=(samples,), dtype="f8", chunks=(1 << 16,)))


def hdf5_filter(data_bytes: int = 400 * MiB) -> bytes:
    """An HDF5 file whose gzip-filtered dataset of zeros inflates to ``data_bytes``."""
    n = data_bytes // 8

    def build(f) -> None:
        d = f.create_dataset("acc", shape=(n,), dtype="f8", chunks=(1 << 17,), compression="gzip",
                             compression_opts=1, fillvalue=1.0)
        step = 1 << 22
        zeros = np.zeros(step)
        for i in range(0, n, step):
            d[i:i + step] = zeros[: min(step, n - i)]

    return _hdf5(build)


def hdf5_chunk_inflating(data_bytes: int = 400 * MiB) -> bytes:
    """An HDF5 file whose one deflated chunk, declared 8 kB, inflates to ``data_bytes``."""
    comp = zlib.compressobj(1)
    zero = bytes(MiB)
    raw = b"".join([comp.compress(zero) for _ in range(data_bytes // MiB)] + [comp.flush()])

    def build(f) -> None:
        d = f.create_dataset("acc", shape=(1024,), dtype="f8", chunks=(1024,), compression="gzip")
        d.id.write_direct_chunk((0,), raw)

    return _hdf5(build)


def hdf5_external_storage(target: Path, samples: int = 4096, matlab: bool = False) -> bytes:
    """An HDF5 (or MAT v7.3) file whose dataset's raw data is the file ``target`` of the server."""
    return _hdf5(lambda f: f.create_dataset("acc", shape=(samples,), dtype="f8",
                                            external=[(str(target), 0, samples * 8)]), userblock=matlab)


def hdf5_external_link(target: Path) -> bytes:
    """An HDF5 file whose signal is an external link into the file ``target``."""
    import h5py

    def build(f) -> None:
        f["acc"] = h5py.ExternalLink(str(target), "/acc")

    return _hdf5(build)


def hdf5_virtual(target: Path, samples: int = 4096) -> bytes:
    """An HDF5 file whose signal is a virtual dataset mapping a dataset of the file ``target``."""
    import h5py

    def build(f) -> None:
        layout = h5py.VirtualLayout(shape=(samples,), dtype="f8")
        layout[:] = h5py.VirtualSource(str(target), "acc", shape=(samples,))
        f.create_virtual_dataset("acc", layout, fillvalue=0.0)

    return _hdf5(build)


def wav_gzip(samples: int = 100_000_000) -> bytes:
    """A gzip-compressed 16-bit mono WAV of ``samples`` zeros (its header honest)."""
    data_bytes = 2 * samples
    header = (b"RIFF" + struct.pack("<I", 36 + data_bytes) + b"WAVEfmt " +
              struct.pack("<IHHIIHH", 16, 1, 1, 25600, 51200, 2, 16) + b"data" + struct.pack("<I", data_bytes))
    out = io.BytesIO()
    with gzip.GzipFile(fileobj=out, mode="wb", compresslevel=1) as gz:
        gz.write(header)
        zero = bytes(MiB)
        for _ in range(data_bytes // MiB):
            gz.write(zero)
        gz.write(bytes(data_bytes % MiB))
    return out.getvalue()


#: name -> (builder, file name, form fields): every bomb answers 413
BOMBS: dict[str, tuple[Callable[[], bytes], str, dict[str, str]]] = {
    "gzip CSV, 128 MiB of text": (gzip_csv, "bomb.csv.gz", {"fs": "25600"}),
    ".npy header of shape (10^12,)": (npy_declared, "bomb.npy", {"fs": "25600"}),
    ".npz member, 400 MB inflated": (npz_member, "bomb.npz", {"fs": "25600"}),
    "HDF5 declaring 80 GB": (hdf5_declared, "bomb.h5", {"fs": "25600"}),
    "HDF5 gzip filter, 400 MB inflated": (hdf5_filter, "bomb.h5", {"fs": "25600"}),
    "HDF5 chunk declared 8 kB, 400 MB inflated": (hdf5_chunk_inflating, "bomb.h5", {"fs": "25600"}),
    "MAT v5 zlib element, 400 MB inflated": (mat5_zlib, "bomb.mat", {"fs": "25600"}),
    "gzip WAV of 10^8 samples": (wav_gzip, "bomb.wav.gz", {}),
}
