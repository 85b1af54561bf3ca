"""The asset's sensors: ``sensor.channels`` through the API, and its clear refusals."""

from __future__ import annotations

from tests.service.helpers import h


def test_channels_round_trip_and_patch(client, keys) -> None:
    channels = [{"channel": "acc1", "position": "driven_y"},
                {"channel": 2, "position": "0.98*driven_y + 0.17*driven_z", "unit": "g"},
                {"channel": "acc3", "position": {"driver_z": 1.0}, "unit": "V", "sensitivity_v_per_m_s2": 0.01}]
    r = client.post("/api/v1/assets", json={"name": "four", "preset": "paper-gb2-stage1",
                                            "sensor": {"unit": "m/s^2", "channels": channels}},
                    headers=h(keys["write"]))
    assert r.status_code == 201, r.text
    assert r.json()["sensor"]["channels"] == channels
    bad = client.patch(f"/api/v1/assets/{r.json()['id']}", json={"sensor": {"channels": channels + [channels[0]]}},
                       headers=h(keys["write"]))
    assert bad.status_code == 422 and "sensor.channels[3]" in bad.json()["detail"]
    kept = client.get(f"/api/v1/assets/{r.json()['id']}", headers=h(keys["read"])).json()
    assert kept["sensor"]["channels"] == channels  # nothing changed by the refused patch


BAD = [
    ([], "non-empty list"),
    ("driven_y", "non-empty list"),
    ([{"channel": "a"}], "position is missing"),
    ([{"channel": "a", "position": "driven_q"}], "unknown coordinate 'driven_q'"),
    ([{"channel": "a", "position": "2 driven_y"}], "weighted sum"),
    ([{"channel": "a", "position": {"driven_y": 0}}], "only zero weights"),
    ([{"channel": -1, "position": "driven_y"}], "channel=-1"),
    ([{"channel": True, "position": "driven_y"}], "channel=True"),
    ([{"channel": "a", "position": "driven_y", "unit": "furlong"}], "unit='furlong'"),
    ([{"channel": "a", "position": "driven_y", "unit": "V"}], "needs sensitivity_v_per_m_s2"),
    ([{"channel": "a", "position": "driven_y", "sensitivity_v_per_m_s2": -2}], "sensitivity_v_per_m_s2=-2"),
    ([{"channel": "a", "position": "driven_y", "place": "left"}], "unknown field 'place'"),
    ([{"channel": "a", "position": "driven_y"}, {"channel": "b", "position": "1*driven_y"}], "repeats the position"),
    ([{"channel": "a", "position": "driven_y"}, {"channel": "a", "position": "driver_y"}], "repeats the channel"),
]


def test_bad_channels_are_422_naming_the_entry(client, keys) -> None:
    for channels, needle in BAD:
        r = client.post("/api/v1/assets", json={"name": "bad", "preset": "paper-gb2-stage1",
                                                "sensor": {"channels": channels}}, headers=h(keys["write"]))
        assert r.status_code == 422, (channels, r.text)
        assert needle in r.json()["detail"] and "sensor.channels" in r.json()["detail"], (channels, r.text)
