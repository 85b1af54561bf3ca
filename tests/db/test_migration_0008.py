"""Migration 0008: the stored analyses' states in the new vocabulary, the wear-depth rollups rebuilt
without the depths that went; downgrade back."""

from __future__ import annotations

import json
from datetime import datetime

import sqlalchemy as sa
from alembic import command

from db.migrate import alembic_config, upgrade
from db.session import make_engine

T0 = datetime(2026, 3, 4, 5)


def _payload(wear, found=True, fm4=3.0):
    return {"mesh": {"teeth": 59, "found": found}, "indicators": {"fm4": fm4}, "wear": wear}


def _wear(depth, lo, hi, state):
    return {"depth_um": depth, "ci95_um": [lo, hi], "state": state, "wear_state": state, "calibrated": True,
            "hours_equivalent": 100.0}


ROWS = [  # payload, stored state
    (_payload(_wear(3.0, 2.5, 3.5, "healthy")), "healthy"),
    (_payload(_wear(6.0, 3.0, 12.0, "mild")), "mild"),  # interval over three bands
    (_payload(_wear(9.0, 8.0, 10.0, "local fault suspected"), fm4=41.0), "local fault suspected"),
    (_payload(None, found=False), None),  # shown as "unknown" before
]


def test_0008_rewrites_states_and_rollups(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'm.db'}"
    upgrade(url, "0004")
    engine = make_engine(url)
    with engine.begin() as c:
        c.execute(sa.text("INSERT INTO assets (id, name, preset, thresholds_um, wear_limit_um, created_at, updated_at) "
                          "VALUES (1, 'a', 'paper-gb2-stage1', '[5, 10, 20]', 20, :t, :t)"), {"t": T0})
        for i, (payload, state) in enumerate(ROWS, start=1):
            t = T0.replace(hour=5 + i)
            c.execute(sa.text("INSERT INTO records (id, asset_id, recorded_at, content_hash, blob, filename, size_bytes, "
                              "fs_hz, samples, channels, read_options, created_at) VALUES (:i, 1, :t, :h, 'x', 'r', 1, 1, "
                              "1, '[]', '{}', :t)"), {"i": i, "t": t, "h": str(i)})
            wear = payload["wear"]
            metrics = {} if wear is None else {"wear_depth_um": [wear["depth_um"], *wear["ci95_um"]]}
            c.execute(sa.text("INSERT INTO analyses (id, record_id, asset_id, recorded_at, state, wear_depth_um, wear_lo_um, "
                              "wear_hi_um, calibrated, payload, metrics, code_version, created_at) VALUES (:i, :i, 1, :t, "
                              ":s, :d, :lo, :hi, 1, :p, :m, 'x', :t)"),
                      {"i": i, "t": t, "s": state, "d": None if wear is None else wear["depth_um"],
                       "lo": None if wear is None else wear["ci95_um"][0], "hi": None if wear is None else wear["ci95_um"][1],
                       "p": json.dumps(payload), "m": json.dumps(metrics)})
            if wear is not None:
                hour = int((t - datetime(1970, 1, 1)).total_seconds() // 3600)
                for table, key, when in (("metric_rollups", "hour", hour), ("metric_rollups_daily", "day", hour // 24)):
                    c.execute(sa.text(f"INSERT INTO {table} (asset_id, metric, {key}, n, total, vmin, vmax, lo, hi) VALUES "
                                      f"(1, 'wear_depth_um', :w, 1, :v, :v, :v, :lo, :hi) ON CONFLICT DO UPDATE SET "
                                      "n = n + 1, total = total + excluded.total, vmax = max(vmax, excluded.vmax), "
                                      "hi = max(hi, excluded.hi)"),
                              {"w": when, "v": wear["depth_um"], "lo": wear["ci95_um"][0], "hi": wear["ci95_um"][1]})
    upgrade(url, "0030")  # the last layout with the payload in the row (0031 moves it out, one way)
    with engine.connect() as c:
        rows = c.execute(sa.text("SELECT state, wear_depth_um, payload, metrics FROM analyses ORDER BY id")).all()
        daily = c.execute(sa.text("SELECT n, total, vmax FROM metric_rollups_daily WHERE metric = 'wear_depth_um'")).all()
    states = [r[0] for r in rows]
    assert states == ["healthy", "uninformative", "unexplained", "no_model"]
    wears = [json.loads(r[2])["wear"] for r in rows]
    assert all(w["wear_state"] == w["state"] for w in wears)
    assert wears[1]["depth_um"] == 6.0 and wears[1]["ci95_um"] == [3.0, 12.0] and wears[1]["reason_code"] is None
    assert wears[2]["depth_um"] is None and wears[2]["reason_code"] == "local_fault" and "41.00" in wears[2]["reason"]
    assert wears[3]["reason_code"] == "no_mesh" and wears[3]["depth_um"] is None
    assert [r[1] for r in rows] == [3.0, 6.0, None, None]
    assert "wear_depth_um" not in json.loads(rows[2][3])
    assert daily == [(2, 9.0, 6.0)]  # the local fault's 9 um left the rollup
    command.downgrade(alembic_config(url), "0004")
    with engine.connect() as c:
        rows = c.execute(sa.text("SELECT state, payload FROM analyses ORDER BY id")).all()
    assert [r[0] for r in rows] == ["healthy", "mild", None, None]
    assert json.loads(rows[2][1])["wear"] is None and json.loads(rows[1][1])["wear"]["state"] == "mild"
    engine.dispose()
