"""Raw-file retention: housekeeping removes the raw files of records older than
``GEARWATCH_RAW_RETENTION_DAYS`` or their asset's ``raw_retention_days``; the records keep their
analyses, stored views, trends and reports, say ``raw: "expired"``, and their raw download is a 410
that says why. A blob shared by records of several assets goes only with the last of them."""

from __future__ import annotations

import json
import time
from datetime import datetime, timedelta, timezone

import pytest
from sqlalchemy import select

from db.models import Analysis, Record
from service.records.documents import service_sessions
from db.session import make_engine
from service.ingest.blobs import open_blob_store
from service.jobs.housekeeping import housekeep
from tests.service.helpers import PRESET, h, synthetic_wav, upload

DAYS_AGO_100 = (datetime.now(timezone.utc) - timedelta(days=100)).isoformat()
AFTER_GRACE = time.time() + 7200  # housekeeping's clock past the grace period of the fresh blobs


@pytest.fixture
def sessions(settings):
    engine = make_engine(settings.database)
    yield service_sessions(settings, engine)
    engine.dispose()


@pytest.mark.contract
def test_expired_records_keep_their_analyses_and_say_why_the_raw_is_gone(client, keys, asset, settings,
                                                                         sessions) -> None:
    old_wav, new_wav = synthetic_wav(0.0, 0), synthetic_wav(5.0, 1)
    old = upload(client, keys["write"], asset["id"], old_wav, recorded_at=DAYS_AGO_100, baseline_depth_um=0).json()
    new = upload(client, keys["write"], asset["id"], new_wav).json()
    # another asset holds the same bytes (dedupe is per asset: one blob), keeping its raw files for 10 years
    other = client.post("/api/v1/assets", json={"name": "keeper", "preset": PRESET, "raw_retention_days": 3650},
                        headers=h(keys["write"])).json()
    assert other["raw_retention_days"] == 3650
    shared = upload(client, keys["write"], other["id"], old_wav, recorded_at=DAYS_AGO_100).json()
    assert shared["content_hash"] == old["content_hash"] and shared["raw"] == "present"
    plot_before = client.get(f"/api/v1/records/{old['id']}/plot", headers=h(keys["read"])).json()
    blobs = open_blob_store(settings)

    done = housekeep(blobs, sessions, settings.housekeeping_grace_s, now=AFTER_GRACE, retention_days=30)
    assert (done.raw_expired, done.blobs_removed) == (1, 0)  # the other asset's record keeps the blob
    got = client.get(f"/api/v1/records/{old['id']}", headers=h(keys["read"])).json()
    assert got["raw"] == "expired" and got["raw_expired_at"] is not None and got["analysis"] is not None
    assert client.get(f"/api/v1/records/{new['id']}", headers=h(keys["read"])).json()["raw"] == "present"
    gone = client.get(f"/api/v1/records/{old['id']}/raw", headers=h(keys["read"]))
    assert gone.status_code == 410 and gone.headers["content-type"].startswith("application/problem+json")
    assert "expired" in gone.json()["detail"] and "GEARWATCH_RAW_RETENTION_DAYS" in gone.json()["detail"]
    assert client.get(f"/api/v1/records/{shared['id']}/raw", headers=h(keys["read"])).content == old_wav
    listed = client.get(f"/api/v1/assets/{asset['id']}/records", headers=h(keys["read"])).json()["data"]
    assert {r["id"]: r["raw"] for r in listed} == {old["id"]: "expired", new["id"]: "present"}

    # the other asset's own retention, shortened by a PATCH: now the last reference goes, and the blob
    r = client.patch(f"/api/v1/assets/{other['id']}", json={"raw_retention_days": 10}, headers=h(keys["write"]))
    assert r.status_code == 200 and r.json()["raw_retention_days"] == 10
    done = housekeep(blobs, sessions, settings.housekeeping_grace_s, now=AFTER_GRACE)  # no global retention
    assert (done.raw_expired, done.blobs_removed, done.bytes_freed) == (1, 1, len(old_wav))
    assert not blobs.exists(blobs.relpath(old["content_hash"]))
    assert blobs.exists(blobs.relpath(new["content_hash"]))
    assert housekeep(blobs, sessions, 0, now=AFTER_GRACE, retention_days=30).raw_expired == 0  # marked once

    # everything but the raw file still answers: plot, trend, asset page, a new report
    assert client.get(f"/api/v1/records/{old['id']}/plot", headers=h(keys["read"])).json() == plot_before
    trend = client.get(f"/api/v1/assets/{asset['id']}/trend", headers=h(keys["read"]))
    assert trend.status_code == 200 and len(trend.json()["points"]) == 2
    page = client.get(f"/assets/{asset['id']}", headers=h(keys["read"]))
    assert page.status_code == 200 and "Order spectrum of the latest record" in page.text
    report = client.post(f"/api/v1/assets/{asset['id']}/reports", headers=h(keys["write"]))
    assert report.status_code == 201, report.text
    summary = client.get(f"/api/v1/reports/{report.json()['id']}", headers=h(keys["read"])).json()["summary"]
    assert summary["figures"] == ["Wear trend", "TSA order spectrum", "TSA waveform"]


def test_retention_is_validated_and_can_be_cleared(client, keys, asset) -> None:
    bad = client.patch(f"/api/v1/assets/{asset['id']}", json={"raw_retention_days": 0}, headers=h(keys["write"]))
    assert bad.status_code == 422 and "raw_retention_days" in bad.text
    ok = client.patch(f"/api/v1/assets/{asset['id']}", json={"raw_retention_days": 90}, headers=h(keys["write"]))
    assert ok.json()["raw_retention_days"] == 90
    cleared = client.patch(f"/api/v1/assets/{asset['id']}", json={"raw_retention_days": None}, headers=h(keys["write"]))
    assert cleared.status_code == 200 and cleared.json()["raw_retention_days"] is None


def test_housekeeping_cli_applies_both_retentions(client, keys, asset, settings, sessions, cli, monkeypatch) -> None:
    old = upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 2), recorded_at=DAYS_AGO_100).json()
    new = upload(client, keys["write"], asset["id"], synthetic_wav(5.0, 3)).json()
    for name, value in (("GEARWATCH_DATABASE_URL", settings.database), ("GEARWATCH_DATA_DIR", str(settings.data_dir)),
                        ("GEARWATCH_RAW_RETENTION_DAYS", "30"), ("GEARWATCH_ANALYSIS_DOC_RETENTION_DAYS", "60")):
        monkeypatch.setenv(name, value)
    code, out, err = cli("housekeeping", "--json")
    assert code == 0, err
    got = json.loads(out)
    # the contract's fields, and the new counts; the fresh blob and document wait for the grace period
    assert {k: got[k] for k in ("staging_removed", "blobs_removed", "bytes_freed", "raw_expired", "docs_expired",
                                "documents_removed")} == {
        "staging_removed": 0, "blobs_removed": 0, "bytes_freed": 0, "raw_expired": 1, "docs_expired": 1,
        "documents_removed": 0}
    with sessions() as s:
        expired = dict(s.execute(select(Record.id, Record.raw_expired_at)).all())
        docs = dict(s.execute(select(Analysis.record_id, Analysis.doc)).all())
    assert expired[old["id"]] is not None and expired[new["id"]] is None
    assert docs[old["id"]] is None and docs[new["id"]] is not None
    answer = client.get(f"/api/v1/records/{old['id']}", headers=h(keys["read"])).json()
    assert answer["raw"] == "expired" and answer["analysis"]["document"] == "expired"
    assert answer["analysis"]["wear"]["depth_um"] == old["analysis"]["wear"]["depth_um"]
