"""File names as clients send them, made safe to store, to show and to send back.

A client's file name is data, not a path nor a header: it may hold a path, control characters
(a bare LF or a NUL drops the connection once it reaches a ``Content-Disposition`` header, and
PostgreSQL text cannot hold a NUL) or any Unicode. The stored name is :func:`safe_filename`; the
name as sent is kept beside it, reversibly escaped (:func:`escaped_filename`); a download sends
both forms of RFC 6266 (:func:`content_disposition`).
"""

from __future__ import annotations

import re
import unicodedata
from urllib.parse import quote

MAX_FILENAME_CHARS = 255
DEFAULT_FILENAME = "upload"
# C0 and C1 control characters and DEL, and Unicode's line and paragraph separators
_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]")


def safe_filename(name: str | None) -> str:
    """The last path component of ``name`` with control characters replaced by ``_``, normalised
    to NFC, at most :data:`MAX_FILENAME_CHARS` characters (the extension kept, since readers use it),
    :data:`DEFAULT_FILENAME` when nothing is left."""
    name = unicodedata.normalize("NFC", name or "")
    name = _CONTROL.sub("_", re.split(r"[/\\]", name)[-1]).strip(" .")
    if len(name) > MAX_FILENAME_CHARS:
        stem, dot, ext = name.rpartition(".")
        ext = dot + ext if dot and len(ext) <= 16 else ""
        name = name[: MAX_FILENAME_CHARS - len(ext)] + ext
    return name or DEFAULT_FILENAME


def escaped_filename(name: str | None) -> str | None:
    """``name`` as sent, with its control characters and ``%`` percent-encoded (UTF-8), so any
    database stores it and :func:`urllib.parse.unquote` gives it back exactly; None for none."""
    if name is None:
        return None
    return re.sub(r"[\x00-\x1f\x7f-\x9f\u2028\u2029%]", lambda m: quote(m.group(), safe=""), name)


def content_disposition(name: str, disposition: str = "attachment") -> str:
    """A ``Content-Disposition`` header for ``name`` (RFC 6266): an ASCII ``filename`` for old
    clients and the exact name as ``filename*`` in UTF-8."""
    name = safe_filename(name)
    ascii_name = "".join(c if " " <= c <= "~" and c not in '"\\' else "_" for c in name)
    header = f'{disposition}; filename="{ascii_name}"'
    if ascii_name != name:
        header += f"; filename*=UTF-8''{quote(name, safe='')}"
    return header
