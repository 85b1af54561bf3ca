"""Pages never read raw files: what they plot is stored with the analysis at upload time; with the
blob directory gone the asset page, a new report and the plot API still answer, the raw download
says it is gone (410), and `gearwatch reanalyze` fills the view data of records without it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from sqlalchemy import func, select, update

from db.models import Analysis
from service.records.documents import service_sessions
from db.session import make_engine
from dsp.analysis import measure
from service.ingest.readers import read_bytes
from service.curves.keys import asset_context
from service.records.intake import record_options
from service.records.meta import meta_of
from service.analysis.views import ENVELOPE_BINS, ENVELOPE_ORDERS, SPECTRUM_BINS, TSA_BUCKETS
from tests.service.helpers import blob_files, h, synthetic_wav, upload

TEETH = 59  # the driver of the paper's stage 1


def _measurement(settings, record_id: int, wav: bytes):
    """The measurement of the raw file, as the pages computed it before view data were stored."""
    from db.models import Asset, Record
    from service.monitor import Monitor

    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:
        record = s.get(Record, record_id)
        asset = s.get(Asset, record.asset_id)
        monitor = Monitor(settings, service_sessions(settings, engine))
        meta = meta_of(record)
        rec = read_bytes(wav, meta.filename, monitor.read_options(asset, meta))
        ctx = asset_context(asset, record.speed_rpm)
        m = measure(rec, record_options(ctx, asset, meta))
    engine.dispose()
    return m


@pytest.mark.contract
def test_plot_data_are_stored_at_upload_and_match_the_raw_file(client, keys, asset, settings) -> None:
    wav = synthetic_wav(3.0, 4)
    rec = upload(client, keys["write"], asset["id"], wav).json()
    plot = client.get(f"/api/v1/records/{rec['id']}/plot", headers=h(keys["read"])).json()
    m = _measurement(settings, rec["id"], wav)
    # the order spectrum up to 5 x teeth + 3 orders at full resolution
    orders = plot["order_spectrum"]
    assert plot["teeth"] == TEETH
    assert orders["order"] == list(range(5 * TEETH + 4))
    np.testing.assert_allclose(orders["amplitude"], m.order_amplitude[: 5 * TEETH + 4], rtol=1e-6)
    assert orders["mesh_orders"] == [TEETH * k for k in range(1, 6)]
    # the Hz spectrum as peak-hold bins: each the largest line of its bin, the global peak kept
    spec = plot["spectrum"]
    full = m.spectrum_amplitude
    step = spec["decimation"]
    assert len(spec["amplitude"]) <= SPECTRUM_BINS and step == math.ceil(full.size / SPECTRUM_BINS)
    for i in (0, 7, 1000, len(spec["amplitude"]) - 1):
        assert spec["amplitude"][i] == pytest.approx(full[i * step:(i + 1) * step].max(), rel=1e-6)
        assert spec["frequency_hz"][i] == pytest.approx(m.spectrum_hz[i * step])
    assert max(spec["amplitude"]) == pytest.approx(full.max(), rel=1e-6)
    # the TSA decimated to the extremes of each bucket, at their own angles
    tsa = plot["tsa"]
    assert tsa["points"] == m.tsa.size and len(tsa["amplitude"]) <= 2 * TSA_BUCKETS
    assert max(tsa["amplitude"]) == pytest.approx(m.tsa.max(), rel=1e-6)
    assert min(tsa["amplitude"]) == pytest.approx(m.tsa.min(), rel=1e-6)
    idx = np.round(np.asarray(tsa["angle_rad"]) / (2 * np.pi) * m.tsa.size).astype(int)
    assert np.all(np.diff(idx) >= 0)
    np.testing.assert_allclose(tsa["amplitude"], m.tsa[idx], rtol=1e-6)
    # the envelope spectrum's first 20 orders
    env = plot["envelope"]
    assert len(env["amplitude"]) <= ENVELOPE_BINS and env["order"][-1] <= ENVELOPE_ORDERS
    within = m.envelope.freqs_hz <= ENVELOPE_ORDERS * m.speed.shaft_hz
    assert max(env["amplitude"]) == pytest.approx(m.envelope.amplitude[within].max(), rel=1e-6)
    assert env["order"][-1] > ENVELOPE_ORDERS - 1
    # small: a few tens of kB per analysis, whatever the record's length
    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:
        size = len(s.scalar(select(Analysis)).views)
    engine.dispose()
    assert size < 40_000


@pytest.mark.contract
def test_pages_and_reports_render_with_the_blob_directory_gone(client, keys, asset, settings) -> None:
    upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0), baseline_depth_um=0)
    latest = upload(client, keys["write"], asset["id"], synthetic_wav(5.0, 1)).json()
    before = client.get(f"/api/v1/records/{latest['id']}/plot", headers=h(keys["read"])).json()
    for raw in blob_files(settings):  # the raw files, not the analysis documents beside them
        raw.unlink()
    page = client.get(f"/assets/{asset['id']}", headers=h(keys["read"]))
    assert page.status_code == 200
    assert 'aria-label="Order spectrum of the latest record' in page.text
    assert client.get(f"/api/v1/records/{latest['id']}/plot", headers=h(keys["read"])).json() == before
    report = client.post(f"/api/v1/assets/{asset['id']}/reports", headers=h(keys["write"]))
    assert report.status_code == 201, report.text
    rid = report.json()["id"]
    summary = client.get(f"/api/v1/reports/{rid}", headers=h(keys["read"])).json()["summary"]
    assert summary["figures"] == ["Wear trend", "TSA order spectrum", "TSA waveform"]
    assert not any("unavailable" in w for w in summary["warnings"])
    html = client.get(f"/api/v1/reports/{rid}", headers={**h(keys["read"]), "Accept": "text/html"})
    assert html.status_code == 200 and 'aria-label="TSA order spectrum"' in html.text
    gone = client.get(f"/api/v1/records/{latest['id']}/raw", headers=h(keys["read"]))
    assert gone.status_code == 410 and gone.headers["content-type"].startswith("application/problem+json")
    assert "no longer in the blob store" in gone.json()["detail"]


@pytest.mark.contract
def test_reanalyze_fills_missing_view_data(client, keys, asset, settings, cli, monkeypatch) -> None:
    first = upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0), baseline_depth_um=0).json()
    second = upload(client, keys["write"], asset["id"], synthetic_wav(5.0, 1)).json()
    before = client.get(f"/api/v1/records/{second['id']}/plot", headers=h(keys["read"])).json()
    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:  # as analyses whose documents retention removed
        s.execute(update(Analysis).values(doc=None))
        s.commit()
    missing = client.get(f"/api/v1/records/{second['id']}/plot", headers=h(keys["read"]))
    assert missing.status_code == 404 and "gearwatch reanalyze" in missing.json()["detail"]
    page = client.get(f"/assets/{asset['id']}", headers=h(keys["read"]))
    assert page.status_code == 200 and "Order spectrum of the latest record" not in page.text
    for name, value in (("GEARWATCH_DATABASE_URL", settings.database), ("GEARWATCH_DATA_DIR", str(settings.data_dir)),
                        ("GEARWATCH_CACHE_DIR", str(settings.cache_dir))):
        monkeypatch.setenv(name, value)
    code, out, err = cli("reanalyze", "--json")
    assert code == 0, err
    assert json.loads(out) == {"reanalyzed": 2, "raw_missing": 0}
    assert client.get(f"/api/v1/records/{second['id']}/plot", headers=h(keys["read"])).json() == before
    # a record whose raw file is gone keeps its analysis and view data
    (settings.data_dir / "blobs" / first["content_hash"][:2] / first["content_hash"]).unlink()
    code, out, err = cli("reanalyze", "--json")
    assert code == 0, err
    assert json.loads(out) == {"reanalyzed": 1, "raw_missing": 1}
    assert client.get(f"/api/v1/records/{first['id']}/plot", headers=h(keys["read"])).status_code == 200
    with service_sessions(settings, engine)() as s:
        assert s.scalar(select(func.count()).select_from(Analysis).where(Analysis.doc.is_not(None))) == 2
    engine.dispose()
