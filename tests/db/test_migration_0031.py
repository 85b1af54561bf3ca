"""Migration 0031 on a database made by the previous release (``fixtures/release_0030.tar.gz``, made
by ``fixtures/make_release_0030.py`` with that release's code: four uploads and a report at
migration 0030, and every API answer of them): upgraded in place, on SQLite or (with
``GEARWATCH_TEST_DATABASE=postgresql``, the fixture's rows copied into a PostgreSQL database at
0030) on PostgreSQL, the bulk is in the blob store and every answer is the same; a run that stops
midway resumes."""

from __future__ import annotations

import json
import tarfile
from pathlib import Path

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from db.migrate import upgrade
from db.session import make_engine
from service.app import create_app
from service.ingest.blobs import ANALYSES, open_blob_store
from service.settings import Settings
from tests.db.fixtures.make_release_0030 import answer_paths, answers
from tests.service.conftest import WEAR_TABLE, postgres_wanted

FIXTURE = Path(__file__).parent / "fixtures" / "release_0030.tar.gz"


def _copy_into(source_url: str, url: str) -> None:
    """The fixture's rows into a database at 0030 (the same schema), table by table in key order."""
    upgrade(url, "0030")
    src, dst = make_engine(source_url), make_engine(url)
    meta = sa.MetaData()
    meta.reflect(dst)
    tables = [t for t in meta.sorted_tables if t.name != "alembic_version"]
    with src.connect() as a, dst.begin() as b:
        for table in reversed(tables):  # what the migrations seeded
            b.execute(table.delete())
        for table in tables:
            rows = [dict(r._mapping) for r in a.execute(sa.select(sa.Table(table.name, sa.MetaData(), autoload_with=src)))]
            if rows:
                b.execute(table.insert(), rows)
                if "id" in table.c:
                    b.execute(sa.text(f"SELECT setval(pg_get_serial_sequence('{table.name}', 'id'), "
                                      f"(SELECT max(id) FROM {table.name}))"))
    src.dispose()
    dst.dispose()


@pytest.fixture
def release(tmp_path, curve_cache, database_url) -> tuple[Settings, dict]:
    with tarfile.open(FIXTURE) as tar:
        tar.extractall(tmp_path / "fixture", filter="data")
    fixture_url = f"sqlite:///{tmp_path / 'fixture' / 'gearwatch.db'}"
    if postgres_wanted():
        _copy_into(fixture_url, database_url)
    else:
        database_url = fixture_url
    settings = Settings(data_dir=tmp_path / "data", cache_dir=curve_cache, database_url=database_url,
                        analysis_workers=0, allowed_hosts=["testserver"], **WEAR_TABLE)
    return settings, json.loads((tmp_path / "fixture" / "answers.json").read_text())


class FailingStore:
    """A blob store that fails after ``n`` documents, as a migration killed midway."""

    def __init__(self, blobs, n: int) -> None:
        self.blobs, self.left = blobs, n

    def put_bytes(self, namespace: str, data: bytes) -> str:
        if self.left == 0:
            raise OSError("the blob store went away")
        self.left -= 1
        return self.blobs.put_bytes(namespace, data)


def test_release_0030_upgrades_in_place_and_answers_the_same(release) -> None:
    settings, fixture = release
    blobs = open_blob_store(settings)
    with pytest.raises(OSError, match="went away"):
        upgrade(settings.database, blobs=FailingStore(blobs, 2))
    engine = make_engine(settings.database)
    with engine.connect() as c:  # two rows moved and kept, the others still in the old layout
        assert c.execute(sa.text("SELECT count(*) FROM analyses WHERE doc IS NOT NULL")).scalar() == 2
        assert c.execute(sa.text("SELECT count(*) FROM analyses WHERE payload IS NOT NULL")).scalar() == 4
    upgrade(settings.database, blobs=blobs)
    upgrade(settings.database, blobs=blobs)  # at head: nothing to do
    inspector = sa.inspect(engine)
    assert not inspector.has_table("analysis_views")
    assert {"payload"} & {c["name"] for c in inspector.get_columns("analyses")} == set()
    with engine.connect() as c:
        docs = c.execute(sa.text("SELECT doc FROM analyses")).scalars().all()
        lone_hours = c.execute(sa.text("SELECT count(*) FROM metric_rollups")).scalar()
    engine.dispose()
    assert len(docs) == 4 and all(blobs.exists(blobs.relpath(d, ANALYSES)) for d in docs)
    assert lone_hours == 0  # the records are a day apart: no hour has two
    with TestClient(create_app(settings)) as client:
        got = answers(client, fixture["key"], answer_paths(fixture["asset_id"], fixture["record_ids"],
                                                           fixture["report_id"]))
    assert set(got) == set(fixture["answers"])
    for path, want in fixture["answers"].items():
        assert got[path]["status"] == want["status"], path
        assert got[path].get("body", want.get("body")) == want.get("body"), path
        assert got[path]["sha256"] == want["sha256"], path
