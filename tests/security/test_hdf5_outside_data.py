"""HDF5 files that read the server's files: external raw storage (also in a MAT
v7.3 file, which is HDF5), external links and virtual datasets are refused before any data is
read, with one 422 whose text does not depend on whether the target exists; nothing is stored."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.ingest.readers import ReadOptions, UnreadableRecord, read_bytes
from service.ingest.structured_formats import HDF5_OUTSIDE
from tests.security import bombs
from tests.service.helpers import h, upload


def _refused(client, keys, asset, data: bytes, name: str) -> str:
    r = upload(client, keys["write"], asset["id"], data, name=name, fs="25600")
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    listed = client.get(f"/api/v1/assets/{asset['id']}/records", headers=h(keys["read"])).json()
    assert listed["count"] == 0
    return r.json()["detail"]


def _database_file(settings) -> Path:
    path = Path(settings.database.removeprefix("sqlite:///"))
    if not path.is_file():  # PostgreSQL: another file of the server
        path = Path(__file__)
    return path


@pytest.mark.parametrize("matlab", [False, True], ids=["hdf5", "mat73"])
def test_hdf5_external_raw_storage_same_answer_whether_the_target_exists(client, keys, asset, settings,
                                                                         matlab: bool) -> None:
    name = "x.mat" if matlab else "x.h5"
    existing = _database_file(settings)
    missing = existing.with_name("no-such-file.db")
    assert existing.stat().st_size > 4096 * 8 / 8 and not missing.exists()
    said_existing = _refused(client, keys, asset, bombs.hdf5_external_storage(existing, 512, matlab), name)
    said_missing = _refused(client, keys, asset, bombs.hdf5_external_storage(missing, 512, matlab), name)
    assert said_existing == said_missing == HDF5_OUTSIDE
    assert str(existing.parent) not in said_existing


@pytest.mark.parametrize("build", [bombs.hdf5_external_link, bombs.hdf5_virtual], ids=["external_link", "virtual_dataset"])
def test_hdf5_external_link_and_virtual_dataset(client, keys, asset, tmp_path, build) -> None:
    import h5py
    import numpy as np

    target = tmp_path / "server-side.h5"
    with h5py.File(target, "w") as f:
        f["acc"] = np.sin(np.arange(4096.0))
    said_existing = _refused(client, keys, asset, build(target), "x.h5")
    said_missing = _refused(client, keys, asset, build(tmp_path / "missing.h5"), "x.h5")
    assert said_existing == said_missing == HDF5_OUTSIDE


def test_hdf5_outside_data_refused_even_beside_a_valid_signal(tmp_path) -> None:
    # a file with a real signal and a link out is refused as a whole: nothing of it is read
    import io

    import h5py
    import numpy as np

    buf = io.BytesIO()
    with h5py.File(buf, "w") as f:
        f["signals/acc"] = np.sin(np.arange(8192.0))
        f["signals/more"] = h5py.ExternalLink(str(tmp_path / "x.h5"), "/acc")
    with pytest.raises(UnreadableRecord) as err:
        read_bytes(buf.getvalue(), "x.h5", ReadOptions(fs_hz=25600))
    assert str(err.value) == HDF5_OUTSIDE
