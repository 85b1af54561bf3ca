"""What the alarm table and the alarm e-mail say of a value: the one its rule compares now beside
the one that raised it, each with its unit, and the raising record's time apart from the clock's."""

from __future__ import annotations

import json
import re
from datetime import datetime, timedelta, timezone

import pytest

from service.notify.channels import email_message
from service.notify.outbox import Delivery
from tests.service.helpers import PRESET, h, synthetic_wav, upload


def test_alarm_table_shows_current_value_units_and_both_times(client, keys) -> None:
    from service.alarms import store as alarm_store

    w = h(keys["write"])
    a = client.post("/api/v1/assets", json={"name": "idle", "preset": PRESET, "path": "east/gb"}, headers=w).json()
    r = client.post("/api/v1/alarm-rules", json={"name": "age", "path": "east", "metric": "data_age_h", "alert": 48},
                    headers=h(keys["admin"]))
    assert r.status_code == 201, r.text
    then = datetime.now(timezone.utc) - timedelta(hours=80)
    assert upload(client, keys["write"], a["id"], synthetic_wav(0.0, 300, duration_s=2.0),
                  recorded_at=then.isoformat()).status_code == 201
    with client.app.state.sessions() as s:  # the scheduler's step 30 h ago raised it at a 50 h age
        alarm_store.tick(s, now=datetime.now(timezone.utc) - timedelta(hours=30))
    page = client.get(f"/assets/{a['id']}", headers=w).text
    row = re.search(r'<tr data-alarm="\d+".*?</tr>', page, re.S).group(0)
    current = float(re.search(r'data-current="([^"]+)"', row).group(1))
    at_raise = float(re.search(r'data-value="([^"]+)"', row).group(1))
    assert current == pytest.approx(80, abs=0.2) and at_raise == pytest.approx(50, abs=0.2)
    assert re.search(r">80(\.\d+)? h<", row) and re.search(r">50(\.\d+)? h<", row), row
    # the record that was the newest at the raise, and the clock's time of the raise, each named
    assert f"record {then:%Y-%m-%d %H:%M}" in row and 'class="raised-clock"' in row, row
    # the event history gives the raising value in its unit too, as the API's events do
    event = re.search(r'<tr data-event="\d+">.*?</tr>', page, re.S).group(0)
    assert re.search(r">50(\.\d+)? h<", event), event
    raised = client.get(f"/api/v1/events?asset_id={a['id']}", headers=w).json()["data"][0]
    assert (raised["metric"], raised["unit"]) == ("data_age_h", "h"), raised


def _delivery(metric: str, value: float, interval: list[float] | None) -> Delivery:
    notice = {"event": {"kind": "raised", "level": "alert", "value": value, "at": "2026-03-02T06:00:00+00:00",
                        "cause": "value", "by": None, "comment": None},
              "alarm": {"rule": "r", "metric": metric, "value": value, "state": "active"},
              "asset": {"id": 1, "name": "gb", "path": "a"}, "interval": interval}
    return Delivery(1, "email", "ops@example.com", json.dumps(notice).encode(), datetime(2026, 3, 2, tzinfo=timezone.utc))


@pytest.mark.parametrize("metric, value, interval, shown", [
    ("data_age_h", 452.13, None, "452.1 h"),
    ("wear_depth_um", 12.5, [11.0, 14.0], "12.5 µm"),
    ("kurtosis", 4.2, None, "4.2\n"),
])
def test_alarm_email_values_carry_the_unit(metric, value, interval, shown) -> None:
    msg = email_message(_delivery(metric, value, interval), "gw@example.com", "http://gw")
    plain = msg.get_body(("plain",)).get_content()
    assert re.search(r"Value\s+" + re.escape(shown), plain), plain
    if interval:
        assert "11 to 14 µm" in plain, plain


def test_every_alarm_metric_has_a_unit_entry() -> None:
    from service.alarms.rules import METRICS
    from service.units import METRIC_UNITS

    assert set(METRICS) <= set(METRIC_UNITS), set(METRICS) - set(METRIC_UNITS)
    assert METRIC_UNITS["data_age_h"] == "h" and METRIC_UNITS["wear_depth_um"] == "um"
