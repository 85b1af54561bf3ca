"""Migration 0032 on a database made by the previous release (``fixtures/release_0030.tar.gz``, see
``test_migration_0031``), with a second report (with a PDF) added at 0031: a run that stops midway
keeps the bodies moved and resumes; after it every report's HTML and PDF answer is the one the old
layout gave from the row's columns, and the bodies are in the blob store's ``reports`` space."""

from __future__ import annotations

import json

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient

from db.migrate import upgrade
from db.session import make_engine
from service.app import create_app
from service.ingest.blobs import REPORTS, open_blob_store
from service.reports.figures import without_inline_style
from tests.db.test_migration_0031 import FailingStore, release  # noqa: F401 - the fixture


def test_report_bodies_move_to_the_blob_store_and_answer_the_same(release) -> None:  # noqa: F811
    settings, fixture = release
    blobs = open_blob_store(settings)
    upgrade(settings.database, "0031", blobs=blobs)
    engine = make_engine(settings.database)
    with engine.begin() as c:  # a second report, with a PDF, as the previous layout kept it
        first = c.execute(sa.text("SELECT * FROM reports")).mappings().one()
        pdf = b"%PDF-1.4 " + bytes(range(256)) * 40
        c.execute(sa.text("INSERT INTO reports (schedule_id, asset_id, period_start, period_end, summary, html, pdf, "
                          "created_at) VALUES (NULL, :a, :s, :e, :m, :h, :p, :c)"),
                  {"a": first["asset_id"], "s": first["period_start"], "e": first["period_end"],
                   "m": first["summary"] if isinstance(first["summary"], str) else json.dumps(first["summary"]),
                   "h": first["html"].replace("</body>", "<p>second</p></body>"), "p": pdf,
                   "c": first["created_at"]})
        before = {r.id: (r.html, None if r.pdf is None else bytes(r.pdf))
                  for r in c.execute(sa.text("SELECT id, html, pdf FROM reports"))}
    with pytest.raises(OSError, match="went away"):
        upgrade(settings.database, blobs=FailingStore(blobs, 1))
    with engine.connect() as c:  # one body moved and kept, the other still in its row
        assert c.execute(sa.text("SELECT count(*) FROM reports WHERE doc IS NOT NULL")).scalar() == 1
        assert c.execute(sa.text("SELECT count(*) FROM reports WHERE html IS NOT NULL")).scalar() == 2
    upgrade(settings.database, blobs=blobs)
    upgrade(settings.database, blobs=blobs)  # at head: nothing to do
    assert {"html", "pdf"} & {c["name"] for c in sa.inspect(engine).get_columns("reports")} == set()
    with engine.connect() as c:
        docs = c.execute(sa.text("SELECT doc FROM reports")).scalars().all()
    engine.dispose()
    assert len(docs) == 2 and all(blobs.exists(blobs.relpath(d, REPORTS)) for d in docs)
    assert any(pdf for _, pdf in before.values()) and len(before) == 2
    with TestClient(create_app(settings)) as client:
        h = {"X-API-Key": fixture["key"]}
        for rid, (html, pdf) in before.items():
            got = client.get(f"/api/v1/reports/{rid}", headers={**h, "Accept": "text/html"})
            assert got.status_code == 200 and got.text == without_inline_style(html), rid
            got = client.get(f"/api/v1/reports/{rid}", headers={**h, "Accept": "application/pdf"})
            if pdf:
                assert got.status_code == 200 and got.content == pdf, rid
            else:
                assert got.status_code == 406, rid
            listed = client.get("/api/v1/reports", headers=h).json()
            formats = next(r["formats"] for r in listed["data"] if r["id"] == rid)
            assert ("application/pdf" in formats) == bool(pdf), rid
