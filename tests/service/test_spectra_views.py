"""The analyst's views over the stored spectra: the spectra of an asset's records as one
answer (a waterfall's rows), read from the view data stored with each analysis."""

from __future__ import annotations

import pytest

from tests.service.helpers import h, synthetic_wav, upload


@pytest.fixture
def two_records(client, keys, asset) -> list[dict]:
    first = upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0), baseline_depth_um=0,
                   recorded_at="2026-11-01T08:00:00Z").json()
    second = upload(client, keys["write"], asset["id"], synthetic_wav(5.0, 1), recorded_at="2026-11-02T08:00:00Z").json()
    return [first, second]


def test_spectra_are_the_stored_spectra_of_the_latest_records(client, keys, asset, two_records) -> None:
    url = f"/api/v1/assets/{asset['id']}/spectra"
    plots = [client.get(f"/api/v1/records/{r['id']}/plot", headers=h(keys["read"])).json() for r in two_records]
    for kind, part, x_key in (("order", "order_spectrum", "order"), ("hz", "spectrum", "frequency_hz"),
                              ("envelope", "envelope", "order")):
        got = client.get(url, params={"kind": kind}, headers=h(keys["read"]))
        assert got.status_code == 200, got.text
        body = got.json()
        assert body["count"] == 2 and body["kind"] == kind
        assert body["x_unit"] == ("Hz" if kind == "hz" else "order")
        assert [d["record_id"] for d in body["data"]] == [r["id"] for r in two_records]  # oldest first
        for d, plot in zip(body["data"], plots):
            assert d["x"] == pytest.approx(plot[part][x_key])
            assert d["amplitude"] == pytest.approx(plot[part]["amplitude"])
    latest = client.get(url, params={"limit": 1}, headers=h(keys["read"])).json()
    assert latest["count"] == 1 and latest["data"][0]["record_id"] == two_records[1]["id"]
    assert latest["data"][0]["recorded_at"].startswith("2026-11-02T08:00:00")


def test_spectra_refuse_bad_queries(client, keys, asset) -> None:
    url = f"/api/v1/assets/{asset['id']}/spectra"
    for params, field in (({"kind": "cepstrum"}, "kind"), ({"limit": 0}, "limit"), ({"limit": 100000}, "limit")):
        bad = client.get(url, params=params, headers=h(keys["read"]))
        assert bad.status_code == 422 and field in bad.text
    assert client.get(url, headers=h(keys["read"])).json() == {"data": [], "count": 0, "kind": "order",
                                                               "x_unit": "order", "units": "m/s^2"}
    missing = client.get("/api/v1/assets/9999/spectra", headers=h(keys["read"]))
    assert missing.status_code == 404 and missing.headers["content-type"].startswith("application/problem+json")


def test_asset_page_draws_the_waterfall_and_the_static_spectrum(client, keys, asset, two_records) -> None:
    page = client.get(f"/assets/{asset['id']}", headers=h(keys["read"]))
    assert page.status_code == 200
    assert 'aria-label="Waterfall of the order spectra of the latest 2 records, newest in front"' in page.text
    for r in two_records:
        assert f'class="trace" data-record="{r["id"]}"' in page.text
    alone = client.get(f"/assets/{asset['id']}/waterfall", params={"records": 2}, headers=h(keys["read"]))
    assert alone.status_code == 200 and alone.headers["content-type"].startswith("image/svg+xml")
    assert alone.text.startswith("<svg") and alone.text.count('class="trace"') == 2
    bad = client.get(f"/assets/{asset['id']}/waterfall", params={"records": 1}, headers=h(keys["read"]))
    assert bad.status_code == 422 and "records=1" in bad.text
    # without JavaScript the page is whole: the static spectrum, its data block for the viewer
    page = page.text
    start = page.index('<figure id="spectrum-chart"')
    figure = page[start:page.index("</figure>", start)]
    assert 'data-spectrum="spectrum-data"' in figure and '<svg role="img"' in figure and "<path d=" in figure
    assert '<script type="application/json" id="spectrum-data">' in page and 'src="/static/spectrum.js"' in page
    js = client.get("/static/spectrum.js")
    assert js.status_code == 200 and len(js.content) < 40_000  # small and vendored: no CDN, no framework
    assert "http" not in js.text.replace("http://www.w3.org/2000/svg", "")


def test_stored_spectra_read_alike_however_the_npz_was_written() -> None:
    """The waterfall's direct reader of view data gives what ``np.load`` gives, and hands files it
    does not know (stored members, other layouts) to ``np.load``."""
    import io
    import zipfile

    import numpy as np

    from service.analysis import views

    rng = np.random.default_rng(1)
    arrays = {"order_amplitude": rng.random(299).astype(np.float32), "spectrum_amplitude": rng.random(4000).astype(np.float32),
              "spectrum_step": 3, "spectrum_df_hz": 0.25, "envelope_amplitude": rng.random(50).astype(np.float32),
              "envelope_step": 2, "envelope_df_hz": 0.5, "shaft_hz": 20.0}
    compressed, stored = io.BytesIO(), io.BytesIO()
    np.savez_compressed(compressed, **arrays)
    np.savez(stored, **arrays)
    other = io.BytesIO()  # not numpy's layout: no ZIP64 extra fields, members in another order
    with zipfile.ZipFile(other, "w", zipfile.ZIP_DEFLATED) as z:
        for name, value in reversed(arrays.items()):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asarray(value))
            z.writestr(f"{name}.npy", buf.getvalue())
    for data in (compressed.getvalue(), stored.getvalue(), other.getvalue()):
        for kind, x, amp in (("order", np.arange(299), arrays["order_amplitude"]),
                             ("hz", np.arange(4000) * 0.75, arrays["spectrum_amplitude"]),
                             ("envelope", np.arange(50) * 1.0 / 20.0, arrays["envelope_amplitude"])):
            got_x, got_amp = views.spectrum_from_bytes(data, kind)
            np.testing.assert_allclose(got_x, x)
            np.testing.assert_array_equal(got_amp, amp)


def _csv(response) -> list[dict[str, str]]:
    import csv
    import io

    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("text/csv")
    assert response.headers["content-disposition"].startswith("attachment; filename=")
    return list(csv.DictReader(io.StringIO(response.text)))


def _num(text: str) -> float | None:
    return None if text == "" else float(text)


def test_csv_exports_parse_back_to_the_json(client, keys, asset, two_records) -> None:
    from datetime import datetime

    read, as_csv = h(keys["read"]), {**h(keys["read"]), "Accept": "text/csv"}
    base = f"/api/v1/assets/{asset['id']}"
    # trends: t,value,lo,hi
    for params in ({"metric": "wear_depth_um"}, {"metric": "rms"}, {"metric": "rms", "bucket": "day"}):
        points = client.get(f"{base}/trend", params=params, headers=read).json()["points"]
        rows = _csv(client.get(f"{base}/trend", params=params, headers=as_csv))
        assert list(rows[0])[:4] == ["t", "value", "lo", "hi"] and len(rows) == len(points) > 0
        for row, p in zip(rows, points):
            assert datetime.fromisoformat(row["t"]) == datetime.fromisoformat(p["t"])
            assert [_num(row[k]) for k in ("value", "lo", "hi")] == [p["value"], p["lo"], p["hi"]]
    # spectra: x,amplitude of one record; record_id,x,amplitude of several
    for kind in ("order", "hz", "envelope"):
        one = client.get(f"{base}/spectra", params={"kind": kind, "limit": 1}, headers=read).json()["data"][0]
        rows = _csv(client.get(f"{base}/spectra", params={"kind": kind, "limit": 1}, headers=as_csv))
        assert list(rows[0]) == ["x", "amplitude"]
        assert [float(r["x"]) for r in rows] == one["x"] and [float(r["amplitude"]) for r in rows] == one["amplitude"]
    both = client.get(f"{base}/spectra", headers=read).json()["data"]
    rows = _csv(client.get(f"{base}/spectra", headers=as_csv))
    assert list(rows[0]) == ["record_id", "x", "amplitude"]
    assert [(int(r["record_id"]), float(r["x"]), float(r["amplitude"])) for r in rows] == \
        [(d["record_id"], x, a) for d in both for x, a in zip(d["x"], d["amplitude"])]
    # records
    records = client.get(f"{base}/records", headers=read).json()["data"]
    rows = _csv(client.get(f"{base}/records", headers=as_csv))
    assert [int(r["id"]) for r in rows] == [r["id"] for r in records]
    for row, rec in zip(rows, records):
        for key in ("operating_hours", "fs_hz", "wear_depth_um", "baseline_depth_um", "size_bytes", "samples"):
            assert _num(row[key]) == rec[key], key
        for key in ("filename", "content_hash", "status"):
            assert row[key] == rec[key]
        assert (row["state"] or None) == rec["state"]
        assert datetime.fromisoformat(row["recorded_at"]) == datetime.fromisoformat(rec["recorded_at"])
    # fleet health
    fleet = client.get("/api/v1/fleet/health", headers=read).json()["assets"]
    rows = _csv(client.get("/api/v1/fleet/health", headers=as_csv))
    assert [int(r["id"]) for r in rows] == [a["id"] for a in fleet]
    for row, a in zip(rows, fleet):
        assert (row["name"], row["path"], row["state"]) == (a["name"], a["path"], a["state"])
        assert _num(row["wear_depth_um"]) == a["wear_depth_um"]
        assert [_num(row["wear_lo_um"]), _num(row["wear_hi_um"])] == (a["wear_ci95_um"] or [None, None])
        assert row["stale"] == str(a["stale"]).lower() and (row["alarm_level"] or None) == a["alarm_level"]
    # without an Accept for CSV, JSON as before; the pages link to the same tables
    assert client.get("/api/v1/fleet/health", headers={**read, "Accept": "*/*"}).headers["content-type"] == "application/json"
    page = client.get(f"/assets/{asset['id']}", headers=read).text
    for link in (f"/assets/{asset['id']}/trend.csv?metric=wear_depth_um", f"/assets/{asset['id']}/spectra.csv?kind=order",
                 f"/assets/{asset['id']}/records.csv"):
        assert f'href="{link}"' in page
        assert _csv(client.get(link, headers=read))
    assert _csv(client.get(f"/assets/{asset['id']}/spectra.csv", params={"records": 2}, headers=read)) == \
        _csv(client.get(f"{base}/spectra", params={"limit": 2}, headers=as_csv))
    assert 'href="/fleet.csv"' in client.get("/", headers=read).text
    assert _csv(client.get("/fleet.csv", headers=read)) == rows


def test_spectra_mark_the_trains_own_lines(client, keys, asset, two_records) -> None:
    import re

    plot = client.get(f"/api/v1/records/{two_records[1]['id']}/plot", headers=h(keys["read"])).json()
    kinds = {m["kind"] for m in plot["markers"]}
    assert {"shaft", "mesh", "sideband"} <= kinds  # a preset without bearings: no bearing orders
    teeth = plot["teeth"]
    by = {m["label"]: m["order"] for m in plot["markers"]}
    assert by["1× mesh 1"] == pytest.approx(teeth) and by["shaft 1"] == pytest.approx(1.0)
    assert by["2× mesh 1 +1× shaft 1"] == pytest.approx(2 * teeth + 1)
    page = client.get(f"/assets/{asset['id']}", headers=h(keys["read"])).text
    drawn = {float(o) for o in re.findall(r'class="marker marker-sideband" data-order="([^"]+)"', page)}
    assert {2 * teeth - 1, 2 * teeth + 1} <= drawn and "mesh ± shaft sidebands" in page


def test_bearing_orders_are_drawn_on_the_order_spectrum() -> None:
    import re

    from service.analysis.twin_views import spectrum_markers
    from service.web import charts
    from tests.twin.test_kinematics import GEAR_FILE
    from twin.kinematics import defect_orders
    from twin.gear_file import gearbox_from_dict

    box = gearbox_from_dict(GEAR_FILE)
    # the monitored stage 2: TSA on the intermediate shaft (3x input)
    plot = {"teeth": 25, "shaft_hz": 8.33, "order_spectrum": {"order": list(range(130)), "amplitude": [0.01] * 130,
                                                              "mesh_orders": [25, 50, 75, 100, 125]}}
    svg = charts.order_spectrum(plot, None, "t", "l", spectrum_markers(box, box.monitored_stage, 129))
    drawn = {(kind, float(o)) for kind, o in re.findall(r'class="marker marker-(\w+)" data-order="([^"]+)"', svg)}
    d = defect_orders(box.bearings[0].bearing)
    for kind in ("bpfo", "bpfi", "bsf", "ftf"):
        assert any(k == kind and o == pytest.approx(3 * getattr(d, kind), rel=1e-4) for k, o in drawn), kind
    assert "bearing defect orders (BPFO, BPFI, BSF, FTF)" in svg and "BPFO 6205" in svg

