"""The analyst's views over the stored spectra (issue 21): the spectra of an asset's records as one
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


def test_asset_page_draws_the_waterfall_of_the_stored_spectra(client, keys, asset, two_records) -> None:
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
