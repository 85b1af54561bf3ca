"""The compact analysis row and its document in the blob store: the compact columns give back what
was stored (lossless where trends, alarms and the prognosis read them), the row stays small, and
the document retention of housekeeping leaves pages, trends and the API answering from the row while
a baseline keeps its document."""

from __future__ import annotations

import time

import numpy as np
import pytest
from sqlalchemy import func, select

from db.compact import decode_measured, decode_metrics, decode_profile, encode_measured, encode_metrics, encode_profile
from db.models import Analysis
from dsp.wear import loglik_grid
from service.ingest.blobs import ANALYSES, open_blob_store
from service.jobs.housekeeping import housekeep
from tests.service.helpers import h, synthetic_wav, upload


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compact_columns_give_back_what_was_stored(seed) -> None:
    rng = np.random.default_rng(seed)
    metrics = {f"m{i}": ([v] * 3 if i % 2 else [v, v - abs(rng.normal()), v + abs(rng.normal())])
               for i, v in enumerate(rng.normal(0, 10.0 ** rng.integers(-6, 6), 25))}
    assert decode_metrics(encode_metrics(metrics)) == metrics  # exact: trends and alarms read these
    grid = loglik_grid(float(rng.uniform(20, 90)))
    value = [round(float(v), 3) for v in -0.5 * ((grid - rng.uniform(0, 20)) / rng.uniform(0.5, 5)) ** 2]
    for depth in (grid.tolist(), sorted(rng.uniform(0, 50, grid.size).tolist())):  # a regular grid and any other
        back = decode_profile(encode_profile({"depth_um": depth, "value": value}))
        assert back["depth_um"] == depth and back["value"] == [v + 0.0 for v in value]
    amplitude = rng.lognormal(0, 2, 57).tolist()
    measured = {"amplitude": amplitude, "stderr": (np.asarray(amplitude) * 0.01).tolist(), "mesh_found": True,
                "shaft_hz": 3.4, "speed_error": None, "warnings": ["w"], "local_fault_found": False}
    back = decode_measured(encode_measured(measured))
    assert {k: v for k, v in back.items() if k not in ("amplitude", "stderr")} == \
        {k: v for k, v in measured.items() if k not in ("amplitude", "stderr")}
    np.testing.assert_allclose(back["amplitude"], amplitude, rtol=1e-7)  # float32: far below the standard errors


def test_document_retention_keeps_rows_pages_and_baselines(client, keys, asset, settings, sessions) -> None:
    base = upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0), baseline_depth_um=0,
                  recorded_at="2026-01-01T00:00:00Z").json()
    later = upload(client, keys["write"], asset["id"], synthetic_wav(5.0, 1), recorded_at="2026-01-02T00:00:00Z").json()
    full = client.get(f"/api/v1/records/{later['id']}", headers=h(keys["read"])).json()
    trend = client.get(f"/api/v1/assets/{asset['id']}/trend?metric=wear_depth_um&bucket=hour",
                       headers=h(keys["read"])).json()
    with sessions() as s:
        row = s.scalar(select(Analysis).where(Analysis.record_id == later["id"]))
        doc, size = row.doc, s.scalar(select(func.length(Analysis.metrics) + func.length(Analysis.measured)
                                             + func.coalesce(func.length(Analysis.loglik), 0))
                                      .where(Analysis.id == row.id))
    assert size < 2000  # the compact binary of a row: its metrics, measurement and likelihood profile
    blobs = open_blob_store(settings)
    assert blobs.exists(blobs.relpath(doc, ANALYSES))
    done = housekeep(blobs, sessions, settings.housekeeping_grace_s, now=time.time() + 7200, doc_retention_days=1)
    assert done.docs_expired == 1 and done.documents_removed == 1
    assert not blobs.exists(blobs.relpath(doc, ANALYSES))
    with sessions() as s:
        assert s.scalar(select(Analysis.doc).where(Analysis.record_id == base["id"])) is not None  # the baseline's
    got = client.get(f"/api/v1/records/{later['id']}", headers=h(keys["read"])).json()
    wear, was = got["analysis"]["wear"], full["analysis"]["wear"]
    assert got["analysis"]["document"] == "expired"
    assert (wear["depth_um"], wear["ci95_um"], wear["state"]) == (was["depth_um"], was["ci95_um"], was["state"])
    assert got["analysis"]["indicators"] == {k: v for k, v in full["analysis"]["indicators"].items() if v is not None}
    assert client.get(f"/api/v1/assets/{asset['id']}/trend?metric=wear_depth_um&bucket=hour",
                      headers=h(keys["read"])).json() == trend
    assert client.get(f"/api/v1/records/{later['id']}/plot", headers=h(keys["read"])).status_code == 404
    for page in (f"/assets/{asset['id']}", f"/assets/{asset['id']}/records/{later['id']}"):
        assert client.get(page, headers=h(keys["read"])).status_code == 200, page
    # the next uploads are still tested against the baseline's stored measurement; two in one hour
    # make that hour's rollup, which the hour trend reads
    for seed, at in ((2, "2026-01-03T00:10:00Z"), (3, "2026-01-03T00:40:00Z")):
        r = upload(client, keys["write"], asset["id"], synthetic_wav(5.0, seed), recorded_at=at)
        assert r.status_code == 201 and r.json()["analysis"]["change"] is not None
    rd = h(keys["read"])
    raw = client.get(f"/api/v1/assets/{asset['id']}/trend?metric=rms", headers=rd).json()["points"]
    hour = client.get(f"/api/v1/assets/{asset['id']}/trend?metric=rms&bucket=hour", headers=rd).json()["points"]
    assert [p["n"] for p in hour] == [1, 1, 2]
    assert hour[-1]["value"] == pytest.approx((raw[-1]["value"] + raw[-2]["value"]) / 2, rel=1e-12)
    assert hour[-1]["hi"] == max(raw[-1]["hi"], raw[-2]["hi"]) and hour[0]["value"] == raw[0]["value"]


def test_documents_written_or_read_are_kept_in_memory(tmp_path) -> None:
    from db.documents import AnalysisDocument, ReportDocument
    from service.ingest.blobs import REPORTS, BlobGone, DirectoryBlobStore
    from service.records.documents import BlobDocuments

    blobs = DirectoryBlobStore(tmp_path / "blobs")
    docs, none_kept = BlobDocuments(blobs, cached=2), BlobDocuments(blobs, cached=0)
    written = [AnalysisDocument({"wear": {"depth_um": float(i)}}, {"amplitude": [1.0, 2.0]}, b"views" * i)
               for i in range(3)]
    names = [docs.put(d) for d in written]
    report = ReportDocument("<p>report</p>", None)
    report_name = none_kept.put(report)
    assert none_kept.get(names[2]) == written[2] and none_kept.get(report_name, REPORTS) == report  # read back
    for name in names:
        blobs.path(blobs.relpath(name, ANALYSES)).unlink()
    # the store's last two documents answer without it (the latest analysis of an asset page under
    # uploads); the oldest is read again, and is gone; a store that keeps none reads each time
    assert docs.get(names[2]) == written[2] and docs.get(names[1]) == written[1]
    with pytest.raises(BlobGone):
        docs.get(names[0])
    with pytest.raises(BlobGone):
        none_kept.get(names[2])
