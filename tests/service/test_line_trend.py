"""The analyst's remaining views: a line picked in a spectrum trended over the asset's records (API,
CSV, the pages' SVG), and the record page (metadata, quality, wear, its three spectra, the raw
file or why it is gone), all from the stored spectra, never a raw file."""

from __future__ import annotations

import csv
import io
import re
import time
from datetime import datetime, timedelta, timezone

import pytest

from service.records.documents import service_sessions
from db.session import make_engine
from service.ingest.blobs import open_blob_store
from service.jobs.housekeeping import housekeep
from tests.service.helpers import PRESET, h, synthetic_wav, upload


@pytest.fixture
def three_records(client, keys, asset) -> list[dict]:
    """Three records of growing wear: the mesh lines grow over them (the synthetic records of the
    other spectrum tests: made once per run)."""
    out = []
    for i, (depth, seed) in enumerate(((0.0, 0), (5.0, 1), (6.0, 1))):
        form = {"recorded_at": f"2026-11-0{i + 1}T08:00:00Z"} | ({"baseline_depth_um": 0} if i == 0 else {})
        r = upload(client, keys["write"], asset["id"], synthetic_wav(depth, seed), **form)
        assert r.status_code == 201, r.text
        out.append(r.json())
    return out


def _spectra(client, key: str, asset_id: int, kind: str) -> list[dict]:
    return client.get(f"/api/v1/assets/{asset_id}/spectra", params={"kind": kind, "limit": 500}, headers=h(key)).json()["data"]


def test_line_trend_reads_the_stored_line_of_every_record(client, keys, asset, three_records) -> None:
    url, read = f"/api/v1/assets/{asset['id']}/spectra/line", h(keys["read"])
    teeth = client.get(f"/api/v1/records/{three_records[0]['id']}/plot", headers=read).json()["teeth"]
    for kind in ("order", "hz", "envelope"):
        spectra = _spectra(client, keys["read"], asset["id"], kind)
        x = spectra[0]["x"][len(spectra[0]["x"]) // 3] if kind != "order" else float(teeth)
        got = client.get(url, params={"kind": kind, "x": x}, headers=read)
        assert got.status_code == 200, got.text
        body = got.json()
        assert body["count"] == 3 and body["kind"] == kind and body["x"] == x
        assert body["x_unit"] == ("Hz" if kind == "hz" else "order")
        assert [p["record_id"] for p in body["data"]] == [r["id"] for r in three_records]  # oldest first
        for p, sp in zip(body["data"], spectra):
            i = sp["x"].index(p["x"])
            assert abs(p["x"] - x) <= (sp["x"][1] - sp["x"][0]) / 2  # the nearest line
            assert p["amplitude"] == sp["amplitude"][i]
    # the first mesh harmonic grows with the wear: the trend shows it
    mesh = client.get(url, params={"x": teeth}, headers=read).json()["data"]
    assert mesh[-1]["amplitude"] > mesh[0]["amplitude"]
    # width: the largest line within +-width of x
    order = _spectra(client, keys["read"], asset["id"], "order")
    wide = client.get(url, params={"x": teeth + 1.2, "width": 2}, headers=read).json()["data"]
    for p, sp in zip(wide, order):
        window = [a for o, a in zip(sp["x"], sp["amplitude"]) if abs(o - (teeth + 1.2)) <= 2]
        assert p["amplitude"] == max(window)


def test_line_trend_csv_parses_back_to_the_json(client, keys, asset, three_records) -> None:
    url, params = f"/api/v1/assets/{asset['id']}/spectra/line", {"kind": "hz", "x": "500"}
    data = client.get(url, params=params, headers=h(keys["read"])).json()["data"]
    got = client.get(url, params=params, headers={**h(keys["read"]), "Accept": "text/csv"})
    assert got.status_code == 200 and got.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(got.text)))
    assert list(rows[0]) == ["t", "value", "record_id", "x"]
    assert [(datetime.fromisoformat(r["t"]), float(r["value"]), int(r["record_id"]), float(r["x"])) for r in rows] == \
        [(datetime.fromisoformat(p["recorded_at"]), p["amplitude"], p["record_id"], p["x"]) for p in data]
    # the page's CSV link gives the same table
    page_csv = client.get(f"/assets/{asset['id']}/line.csv", params=params, headers=h(keys["read"]))
    assert page_csv.status_code == 200 and page_csv.text == got.text


BAD_INPUT = [({"kind": "cepstrum", "x": "3"}, "'cepstrum'"), ({"x": "abc"}, "'abc'"), ({"x": "nan"}, "nan"),
             ({"x": "-2"}, "-2"), ({"x": "1e9"}, "1000000000"), ({"x": "20", "width": "wide"}, "'wide'"),
             ({"x": "20", "width": "-1"}, "-1"), ({"x": ""}, "x=")]


def test_line_trend_refuses_bad_input_quoting_it(client, keys, asset, three_records) -> None:
    for url in (f"/api/v1/assets/{asset['id']}/spectra/line", f"/assets/{asset['id']}/line.svg"):
        for params, quoted in BAD_INPUT:
            bad = client.get(url, params=params, headers=h(keys["read"]))
            assert bad.status_code == 422, (url, params, bad.text)
            assert bad.headers["content-type"].startswith("application/problem+json")
            assert quoted in bad.json()["detail"], bad.text


def test_line_trend_of_an_asset_without_spectra_is_empty(client, keys, asset) -> None:
    got = client.get(f"/api/v1/assets/{asset['id']}/spectra/line", params={"x": 3}, headers=h(keys["read"]))
    assert got.status_code == 200 and got.json()["data"] == [] and got.json()["count"] == 0
    assert client.get("/api/v1/assets/9999/spectra/line", params={"x": 3}, headers=h(keys["read"])).status_code == 404


def test_the_pages_line_trend_is_an_svg_of_the_same_points(client, keys, asset, three_records) -> None:
    data = client.get(f"/api/v1/assets/{asset['id']}/spectra/line", params={"x": 20}, headers=h(keys["read"])).json()["data"]
    svg = client.get(f"/assets/{asset['id']}/line.svg", params={"x": 20}, headers=h(keys["read"]))
    assert svg.status_code == 200 and svg.headers["content-type"].startswith("image/svg+xml")
    assert svg.text.startswith("<svg") and "order spectrum line at order 20, over 3 records" in svg.text
    drawn = re.findall(r'class="point" data-record="(\d+)" data-amplitude="([^"]+)"', svg.text)
    assert [(int(r), float(a)) for r, a in drawn] == [(p["record_id"], p["amplitude"]) for p in data]
    # without JavaScript each spectrum of the page has a form that asks for it
    page = client.get(f"/assets/{asset['id']}", headers=h(keys["read"])).text
    for kind in ("order", "hz", "envelope"):
        assert f'<input type="hidden" name="kind" value="{kind}">' in page
    assert page.count(f'action="/assets/{asset["id"]}/line.svg"') == 3
    # and links to the mesh harmonics' trends
    teeth = client.get(f"/api/v1/records/{three_records[0]['id']}/plot", headers=h(keys["read"])).json()["teeth"]
    link = f'/assets/{asset["id"]}/line.svg?kind=order&amp;x={teeth}'
    assert f'<a href="{link}">1× mesh</a>' in page
    mesh = client.get(link.replace("&amp;", "&"), headers=h(keys["read"]))
    assert mesh.status_code == 200 and f"order spectrum line at order {teeth}, over 3 records" in mesh.text
    assert client.get(f"/assets/{asset['id']}/line.svg", params={"x": 20}, follow_redirects=False).status_code == 303  # sign in first


def test_record_page(client, keys, asset, three_records) -> None:
    record = three_records[-1]
    url = f"/assets/{asset['id']}/records/{record['id']}"
    page = client.get(url, headers=h(keys["read"]))
    assert page.status_code == 200, page.text
    text = page.text
    assert f"Record {record['id']} of gb2" in text and "2026-11-03 08:00:00" in text and "12800 Hz" in text
    state = re.search(r'id="record-state">([^<]+)<', text)[1]
    assert state == record["analysis"]["wear"]["state"]
    assert f"{record['wear_depth_um']:.2f} µm" in re.search(r'id="record-wear">(.*?)</dd>', text)[1]
    # its three spectra, each a static figure with its viewer's data, and the twin's expectation on the order one
    for element, data in (("spectrum-chart", "spectrum-data"), ("spectrum-hz-chart", "spectrum-hz-data"),
                          ("spectrum-envelope-chart", "spectrum-envelope-data")):
        assert f'<figure id="{element}"' in text and f'<script type="application/json" id="{data}">' in text
    assert "twin expectation" in text and f"record {record['id']}: Hz spectrum" in text
    # each spectrum's CSV: this record's stored lines
    for kind, part, key in (("order", "order_spectrum", "order"), ("hz", "spectrum", "frequency_hz"),
                            ("envelope", "envelope", "order")):
        link = f"{url}/spectrum.csv?kind={kind}"
        assert f'href="{link}"' in text
        rows = list(csv.DictReader(io.StringIO(client.get(link, headers=h(keys["read"])).text)))
        plot = client.get(f"/api/v1/records/{record['id']}/plot", headers=h(keys["read"])).json()[part]
        assert [float(r["x"]) for r in rows] == pytest.approx(plot[key]) and \
            [float(r["amplitude"]) for r in rows] == plot["amplitude"]
    bad = client.get(f"{url}/spectrum.csv", params={"kind": "cepstrum"}, headers=h(keys["read"]))
    assert bad.status_code == 422 and "'cepstrum'" in bad.json()["detail"]
    # the raw file, as the API gives it
    link = re.search(r'href="(/assets/\d+/records/\d+/raw)"', text)[1]
    raw = client.get(link, headers=h(keys["read"]))
    assert raw.status_code == 200 and raw.content == client.get(f"/api/v1/records/{record['id']}/raw",
                                                                headers=h(keys["read"])).content
    assert "attachment" in raw.headers["content-disposition"]
    # linked from the asset page's records, and back
    assert f'href="{url}"' in client.get(f"/assets/{asset['id']}", headers=h(keys["read"])).text
    assert f'href="/assets/{asset["id"]}#records"' in text
    # another asset's record, or none, is a 404; without a key, the sign-in
    other = client.post("/api/v1/assets", json={"name": "other", "preset": PRESET}, headers=h(keys["write"])).json()
    assert client.get(f"/assets/{other['id']}/records/{record['id']}", headers=h(keys["read"])).status_code == 404
    assert client.get(f"/assets/{asset['id']}/records/99999", headers=h(keys["read"])).status_code == 404
    assert client.get(url, follow_redirects=False).status_code == 303


def test_record_page_without_estimate_and_without_raw_file(client, keys, settings) -> None:
    """A record of an asset whose operating point is outside its range (no curve: no estimate), and
    whose raw file the retention removed: the page shows what it has and says what is gone."""
    spec = {"name": "no-model", "preset": PRESET, "operating_range": {"speed_rpm": [300.0, 400.0]}}
    asset = client.post("/api/v1/assets", json=spec, headers=h(keys["write"])).json()
    long_ago = (datetime.now(timezone.utc) - timedelta(days=100)).isoformat()
    record = upload(client, keys["write"], asset["id"], synthetic_wav(3.0, 70), recorded_at=long_ago).json()
    assert record["wear_depth_um"] is None
    engine = make_engine(settings.database)
    try:
        done = housekeep(open_blob_store(settings), service_sessions(settings, engine), settings.housekeeping_grace_s,
                         now=time.time() + 7200, retention_days=30)
    finally:
        engine.dispose()
    assert done.raw_expired == 1
    url = f"/assets/{asset['id']}/records/{record['id']}"
    page = client.get(url, headers=h(keys["read"]))
    assert page.status_code == 200, page.text
    wear = re.search(r'id="record-wear">(.*?)</dd>', page.text)[1]
    assert wear.startswith("none") and record["analysis"]["wear"]["reason"] in wear.replace("&#39;", "'")
    assert re.search(r'id="record-state">([^<]+)<', page.text)[1] == (record["state"] or "no_model")
    raw = re.search(r'id="record-raw">(.*?)</dd>', page.text)[1]
    assert raw.startswith("gone") and "retention" in raw and "href" not in raw
    assert 'id="spectrum-chart"' in page.text  # the stored spectra stay
    gone = client.get(f"{url}/raw", headers=h(keys["read"]))
    assert gone.status_code == 410 and "expired" in gone.json()["detail"]
