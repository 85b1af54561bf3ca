"""The analysis document: the full analysis of a record (the API's analysis object, the whole
measurement, the plotted arrays) as one compressed document in the blob store, beside its raw file,
while the database keeps the compact row (``db.models.Analysis``).

Format (version 1): ``GWAD`` and a version byte, a little-endian uint32 ``n``, ``n`` bytes of
zlib-compressed JSON ``{"payload": ..., "measured": ...}``, then the view data to the end (the
compressed NPZ of ``service.analysis.views.view_bytes``; nothing when the analysis has none). A
page that needs the analysis object alone inflates only the JSON.

A row is given its document with :func:`set_document`; the session's ``before_flush`` writes it to
the session's :class:`DocumentStore` (``session.info[DOCUMENTS]``, see ``db.session``) and sets the
row's ``doc`` to its SHA-256 before the row is written, so no committed row names a document that is
not stored (a rolled-back one leaves an unreferenced document, which housekeeping removes).
Documents are content-addressed and never change, so a store may cache them by name.

A report's rendered body (its HTML and PDF) is a document of its own, a :class:`ReportDocument`
(format version 1: ``GWRD`` and a version byte, a little-endian uint32 ``n``, ``n`` bytes of the
zlib-compressed UTF-8 HTML, then the PDF's bytes as they are, already compressed, to the end; nothing
when the report has none), given to a ``db.models.Report`` row and written the same way, in its own
space of the store (``REPORTS``).
"""

from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

from sqlalchemy import inspect as sa_inspect
from sqlalchemy.orm import Session, object_session
from sqlalchemy.orm.attributes import flag_modified

MAGIC = b"GWAD\x01"
REPORT_MAGIC = b"GWRD\x01"
#: the store's spaces of the two kinds of document (``service.ingest.blobs.DOCUMENT_SPACES``)
ANALYSES, REPORTS = "analyses", "reports"
#: the session ``info`` key of the document store
DOCUMENTS = "analysis_documents"
_PENDING, _LOADED, _STORE = "_gw_pending_doc", "_gw_doc", "_gw_doc_store"


class DocumentError(ValueError):
    """Bytes that are not an analysis document, or a row whose document cannot be reached."""


@dataclass(frozen=True, slots=True)
class AnalysisDocument:
    """One analysis's full document (module docstring); ``expired``: a summary made from the row
    because its document's retention removed it."""

    payload: dict[str, Any]
    measured: dict[str, Any] | None
    views: bytes | None
    expired: bool = False
    SPACE: ClassVar[str] = ANALYSES

    def to_bytes(self) -> bytes:
        body = zlib.compress(json.dumps({"payload": self.payload, "measured": self.measured},
                                        separators=(",", ":")).encode(), 6)
        return MAGIC + struct.pack("<I", len(body)) + body + (self.views or b"")

    @staticmethod
    def from_bytes(data: bytes) -> AnalysisDocument:
        if data[:len(MAGIC)] != MAGIC:
            raise DocumentError(f"not an analysis document (it starts {data[:8]!r}, not {MAGIC!r})")
        at = len(MAGIC)
        (n,) = struct.unpack_from("<I", data, at)
        parts = json.loads(zlib.decompress(data[at + 4:at + 4 + n]))
        views = data[at + 4 + n:]
        return AnalysisDocument(parts["payload"], parts["measured"], views or None)


@dataclass(frozen=True, slots=True)
class ReportDocument:
    """One report's rendered body (module docstring)."""

    html: str
    pdf: bytes | None
    SPACE: ClassVar[str] = REPORTS

    def to_bytes(self) -> bytes:
        body = zlib.compress(self.html.encode(), 6)
        return REPORT_MAGIC + struct.pack("<I", len(body)) + body + (self.pdf or b"")

    @staticmethod
    def from_bytes(data: bytes) -> ReportDocument:
        if data[:len(REPORT_MAGIC)] != REPORT_MAGIC:
            raise DocumentError(f"not a report document (it starts {data[:8]!r}, not {REPORT_MAGIC!r})")
        at = len(REPORT_MAGIC)
        (n,) = struct.unpack_from("<I", data, at)
        pdf = data[at + 4 + n:]
        return ReportDocument(zlib.decompress(data[at + 4:at + 4 + n]).decode(), pdf or None)


Document = AnalysisDocument | ReportDocument
_KINDS: dict[str, Any] = {ANALYSES: AnalysisDocument, REPORTS: ReportDocument}


def decode(space: str, data: bytes) -> Document:
    """The document of ``space`` (``ANALYSES`` or ``REPORTS``) those bytes hold."""
    kind = _KINDS.get(space)
    if kind is None:
        raise DocumentError(f"no kind of document lives in space {space!r} (known: {sorted(_KINDS)})")
    return kind.from_bytes(data)


class DocumentStore(Protocol):
    """Where documents live (``service.records.documents.BlobDocuments``)."""

    def put(self, doc: Document) -> str:
        """Store a document (its bytes in its ``SPACE``); its SHA-256."""

    def get(self, digest: str, space: str = ANALYSES) -> Document:
        """The document of that SHA-256 in ``space``."""


def set_document(row: Any, doc: Document) -> None:
    """Give an analysis row (or a report row) a new document, written when the session flushes the row (a stored row
    is marked changed: the document is no mapped column, so the session would not flush it)."""
    setattr(row, _PENDING, doc)
    if sa_inspect(row).persistent:
        flag_modified(row, "doc")


def analysis_document(row: Any) -> AnalysisDocument:
    """The row's document: the one set and not yet flushed, the stored one (read through the store
    of the session that loaded or wrote the row), or its summary once retention removed it."""
    pending = getattr(row, _PENDING, None)
    if pending is not None:
        return pending
    if row.doc is None:
        return AnalysisDocument(summary_payload(row), row.measured, None, expired=True)
    return _stored(row, ANALYSES)


def report_document(row: Any) -> ReportDocument | None:
    """A report row's body: the one set and not yet flushed, else the stored one; None: none yet."""
    pending = getattr(row, _PENDING, None)
    if pending is not None:
        return pending
    return None if row.doc is None else _stored(row, REPORTS)


def _stored(row: Any, space: str) -> Any:
    loaded = getattr(row, _LOADED, None)
    if loaded is not None and loaded[0] == row.doc:
        return loaded[1]
    store = getattr(row, _STORE, None)
    if store is None:
        s = object_session(row)
        store = None if s is None else s.info.get(DOCUMENTS)
    if store is None:
        raise DocumentError(f"{row.__tablename__} row {row.id} was read by a session without a document "
                            "store; open sessions with db.session.session_factory(engine, documents)")
    doc = store.get(row.doc, space)
    setattr(row, _LOADED, (row.doc, doc))
    return doc


def remember_store(row: Any, context: Any) -> None:
    """The ORM ``load`` event of analysis and report rows: the loading session's store stays with the row, so a
    row read in a session that has closed since still reaches its document."""
    store = context.session.info.get(DOCUMENTS)
    if store is not None:
        setattr(row, _STORE, store)


def write_pending(session: Session, _context: Any, _instances: Any) -> None:
    """``before_flush``: store the documents set on rows and name them in the rows (module docstring)."""
    rows = [r for r in (*session.new, *session.dirty) if getattr(r, _PENDING, None) is not None]
    if not rows:
        return
    store = session.info.get(DOCUMENTS)
    if store is None:
        raise DocumentError(f"a {type(rows[0]).__name__} with a new document is flushed by a session without a document "
                            "store; open sessions with db.session.session_factory(engine, documents)")
    for row in rows:
        doc = getattr(row, _PENDING)
        row.doc = store.put(doc)
        setattr(row, _LOADED, (row.doc, doc))
        setattr(row, _STORE, store)
        delattr(row, _PENDING)


#: metrics that are not indicators of the analysis object (``service.records.rows.metrics_of``)
_NOT_INDICATORS = {"wear_depth_um", "p_over_limit", "wear_depth_tracked_um", "unexplained",
                   "local_fault_severity_db", "velocity_rms_mm_s"}


def summary_payload(row: Any) -> dict[str, Any]:
    """What the row alone says of the analysis object, for a record whose document retention removed:
    the wear estimate, the indicators, the first harmonics, the vibration level, the speed."""
    m = row.metrics or {}
    wear: dict[str, Any] | None = None
    if row.state is not None or row.wear_depth_um is not None:
        wear = {"depth_um": row.wear_depth_um, "state": row.state, "calibrated": bool(row.calibrated),
                "state_probability": row.state_probability, "p_over_limit": row.p_over_limit}
        if row.wear_depth_um is not None:
            wear["ci95_um"] = [row.wear_lo_um, row.wear_hi_um]
        if row.loglik is not None:
            wear["loglik"] = row.loglik
        if row.fitted_torque_nm is not None:
            wear["operating_point"] = {"torque_nm": row.fitted_torque_nm}
        t = m.get("wear_depth_tracked_um")
        if t is not None:
            wear["tracked"] = {"depth_um": t[0], "ci95_um": [t[1], t[2]]}
    harmonics = [{"k": int(k[1:]), "amplitude": v[0]} for k, v in m.items() if k[:1] == "h" and k[1:].isdigit()]
    out: dict[str, Any] = {
        "document": "expired",
        "wear": wear,
        "indicators": {k: v[0] for k, v in m.items() if k not in _NOT_INDICATORS and not (k[:1] == "h" and k[1:].isdigit())},
        "harmonics": harmonics,
        "speed": None if row.speed_rpm is None else {"shaft_rpm": row.speed_rpm},
        "change": None if row.change_p_value is None else {"p_value": row.change_p_value},
        "curve": None if row.curve_hash is None else {"input_hash": row.curve_hash},
        "quality": {"warnings": list((row.measured or {}).get("warnings") or []), "errors": []},
    }
    if "velocity_rms_mm_s" in m:
        out["vibration_level"] = {"velocity_rms_mm_s": m["velocity_rms_mm_s"][0]}
    return out
