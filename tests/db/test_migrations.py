"""Migrations: a fresh database reaches head with every table; an existing database at 0002 with
data is upgraded and its derived tables are filled from what it holds; downgrade and upgrade again."""

from __future__ import annotations

from datetime import datetime, timezone

import pytest
import sqlalchemy as sa

from db.migrate import alembic_config, upgrade
from db.models import Base
from db.session import make_engine


def test_fresh_database_has_every_table(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'a.db'}"
    upgrade(url)
    engine = make_engine(url)
    assert set(Base.metadata.tables) <= set(sa.inspect(engine).get_table_names())
    engine.dispose()


def test_upgrade_from_0002_fills_derived_tables(tmp_path) -> None:
    from alembic import command

    url = f"sqlite:///{tmp_path / 'b.db'}"
    upgrade(url, "0002")
    engine = make_engine(url)
    t = datetime(2026, 1, 2, 3, tzinfo=timezone.utc).replace(tzinfo=None)
    with engine.begin() as c:
        c.execute(sa.text("INSERT INTO assets (id, name, preset, thresholds_um, wear_limit_um, created_at, updated_at) "
                          "VALUES (1, 'a', 'paper-gb2-stage1', '[5, 10, 20]', 20, :t, :t)"), {"t": t})
        for i in (1, 2):
            c.execute(sa.text("INSERT INTO records (id, asset_id, recorded_at, content_hash, blob, filename, size_bytes, "
                              "fs_hz, samples, channels, read_options, created_at) VALUES (:i, 1, :t, :h, 'x', 'r', 1, 1, 1, "
                              "'[]', '{}', :t)"), {"i": i, "t": t.replace(hour=3 + i), "h": str(i)})
            c.execute(sa.text("INSERT INTO analyses (id, record_id, asset_id, recorded_at, calibrated, payload, metrics, "
                              "code_version, created_at) VALUES (:i, :i, 1, :t, 1, '{}', '{}', 'x', :t)"),
                      {"i": i, "t": t.replace(hour=3 + i)})
        for hour, v in ((491907, 1.0), (491908, 3.0)):
            c.execute(sa.text("INSERT INTO metric_rollups VALUES (1, 'wear_depth_um', :h, 1, :v, :v, :v, :v, :v)"),
                      {"h": hour, "v": v})
    upgrade(url, "0030")  # to go back down below: 0031 moves the payloads out one way
    with engine.connect() as c:
        daily = c.execute(sa.text("SELECT day, n, total, vmin, vmax FROM metric_rollups_daily")).all()
        latest = c.execute(sa.text("SELECT asset_id, analysis_id FROM asset_latest")).all()
    assert daily == [(491907 // 24, 2, 4.0, 1.0, 3.0)]
    assert latest == [(1, 2)]
    command.downgrade(alembic_config(url), "0002")
    assert "asset_latest" not in sa.inspect(engine).get_table_names()
    upgrade(url)
    assert "asset_latest" in sa.inspect(make_engine(url)).get_table_names()
    engine.dispose()


def test_0009_moves_assets_to_the_root_and_downgrades(tmp_path) -> None:
    from alembic import command

    url = f"sqlite:///{tmp_path / 'c.db'}"
    upgrade(url, "0004")
    engine = make_engine(url)
    t = datetime(2026, 1, 2, tzinfo=timezone.utc).replace(tzinfo=None)
    with engine.begin() as c:
        c.execute(sa.text("INSERT INTO assets (id, name, preset, thresholds_um, wear_limit_um, created_at, updated_at) "
                          "VALUES (1, 'a', 'paper-gb2-stage1', '[5, 10, 20]', 20, :t, :t)"), {"t": t})
    upgrade(url, "0009")
    with engine.connect() as c:
        assert c.execute(sa.text("SELECT path FROM assets")).all() == [("",)]
    tables = set(sa.inspect(engine).get_table_names())
    assert {"alarm_rules", "alarms", "alarm_events", "alarm_states"} <= tables
    with engine.begin() as c:  # one open alarm per asset and rule, any number of cleared ones
        for state in ("cleared", "cleared", "active"):
            c.execute(sa.text("INSERT INTO alarms (asset_id, rule, rule_path, metric, level, state, raised_at) "
                              "VALUES (1, 'wear', '', 'wear_depth_um', 'alert', :s, :t)"), {"s": state, "t": t})
    with pytest.raises(sa.exc.IntegrityError), engine.begin() as c:
        c.execute(sa.text("INSERT INTO alarms (asset_id, rule, rule_path, metric, level, state, raised_at) "
                          "VALUES (1, 'wear', '', 'wear_depth_um', 'alert', 'acknowledged', :t)"), {"t": t})
    command.downgrade(alembic_config(url), "0004")
    assert "alarms" not in sa.inspect(engine).get_table_names()
    assert "path" not in {c["name"] for c in sa.inspect(engine).get_columns("assets")}
    upgrade(url, "0009")
    engine.dispose()
