"""The fleet page's sparklines kept with the latest pointer (service.fleet.sparklines): after uploads in
and out of time order and after a record is deleted, the kept points are those computed from the
rollups, and the fleet page draws them."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

from db.models import AssetLatest
from service.records.documents import service_sessions
from db.session import make_engine
from service.fleet import sparklines
from tests.service.helpers import h, synthetic_wav, upload


def _kept_and_computed(settings, asset_id: int) -> tuple[list[float] | None, list[float]]:
    engine = make_engine(settings.database)
    try:
        with service_sessions(settings, engine)() as s:
            kept = s.get(AssetLatest, asset_id).wear_spark_um
            return kept, sparklines.wear_points(s, [asset_id]).get(asset_id, [])
    finally:
        engine.dispose()


def test_kept_sparkline_follows_uploads_and_deletions(client, keys, asset, settings) -> None:
    aid, w = asset["id"], keys["write"]
    t0 = datetime(2026, 5, 4, 6, tzinfo=timezone.utc)
    # baseline, then records 5 and 1 day(s) later, then one between them (out of order)
    ids = []
    for i, (days, depth) in enumerate(((0, 0.0), (5, 6.0), (1, 2.0), (3, 4.0))):
        form = {"recorded_at": (t0 + timedelta(days=days)).isoformat()} | ({"baseline_depth_um": 0} if i == 0 else {})
        r = upload(client, w, aid, synthetic_wav(depth, 40 + i), f"r{i}.wav", **form)
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
        kept, computed = _kept_and_computed(settings, aid)
        assert kept == computed and len(computed) >= 1
    assert len(kept) >= 2  # four days in 2-day steps (of days since the epoch): at least two points
    page = client.get("/", headers=h(keys["read"]))
    assert page.status_code == 200 and page.text.count('class="spark"') == 1
    assert sparklines.svg(kept) in page.text
    r = client.delete(f"/api/v1/records/{ids[1]}", headers=h(keys["admin"]))
    assert r.status_code in (200, 204), r.text
    after, computed = _kept_and_computed(settings, aid)
    assert after == computed and after != kept  # the latest record gone: its step gone too


def test_svg_needs_two_finite_points() -> None:
    assert sparklines.svg([1.0]) == "" and sparklines.svg([1.0, float("nan")]) == ""
    assert sparklines.svg([1.0, None, 2.0]).count(",") == 2
