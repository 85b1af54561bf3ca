"""Inputs that gave a 500: each is now a clear 4xx problem (or, for the file names,
a stored record whose name is safe and whose download works), with nothing stored on rejection."""

from __future__ import annotations

from urllib.parse import unquote

import httpx

from service.ingest.filenames import content_disposition, escaped_filename, safe_filename
from tests.security import bombs
from tests.service.helpers import h, synthetic_wav, upload, variant


def _count(client, keys, asset) -> int:
    return client.get(f"/api/v1/assets/{asset['id']}/records", headers=h(keys["read"])).json()["count"]


def _problem(r: httpx.Response, status: int) -> str:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    return r.json()["detail"]


def test_zip_member_not_npy(client, keys, asset) -> None:
    detail = _problem(upload(client, keys["write"], asset["id"], bombs.npz_not_npy(), "r.npz", fs="25600"), 422)
    assert "'record.csv'" in detail and ".npy" in detail
    assert _count(client, keys, asset) == 0


def test_huge_declared_size(client, keys, asset) -> None:
    detail = _problem(upload(client, keys["write"], asset["id"], bombs.npy_declared(), "r.npy", fs="25600"), 413)
    assert "1,000,000,000,000" in detail
    assert _count(client, keys, asset) == 0


def test_recorded_at_overflow(client, keys, asset) -> None:
    for when in ("0001-01-01T00:00:00+01:00", "9999-12-31T23:59:59-01:00", "1969-12-31T23:59:59Z",
                 "2200-01-01T00:00:00Z"):
        detail = _problem(upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0), recorded_at=when), 422)
        assert detail.startswith("recorded_at=") and ("out of range" in detail or "outside its bounds" in detail), detail
    assert _count(client, keys, asset) == 0


def test_pulses_per_rev_not_a_count(client, keys, asset) -> None:
    for value in ("1e309", "nan", "-inf", "2.5", "0"):
        detail = _problem(upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0), pulses_per_rev=value), 422)
        assert "pulses_per_rev" in detail, (value, detail)
    assert _count(client, keys, asset) == 0


def _raw_multipart(filename: bytes, data: bytes) -> tuple[bytes, str]:
    """A form with a file part whose name is sent as these exact bytes (clients escape control
    characters; an attacker does not)."""
    boundary = "gearwatch-boundary-7f3a"
    body = (f"--{boundary}\r\n".encode() + b'Content-Disposition: form-data; name="file"; filename="' + filename +
            b'"\r\nContent-Type: application/octet-stream\r\n\r\n' + data + f"\r\n--{boundary}--\r\n".encode())
    return body, f"multipart/form-data; boundary={boundary}"


def _download(client, keys, record_id: int) -> httpx.Response:
    r = client.get(f"/api/v1/records/{record_id}/raw", headers=h(keys["read"]))
    assert r.status_code == 200, r.text
    return r


def test_download_unicode_filename_rfc6266(client, keys, asset) -> None:
    wav = synthetic_wav(0.0, 0)
    r = upload(client, keys["write"], asset["id"], wav, name="振动.wav")
    assert r.status_code == 201, r.text
    assert r.json()["filename"] == "振动.wav" == r.json()["original_filename"]
    got = _download(client, keys, r.json()["id"])
    assert got.content == wav
    disposition = got.headers["content-disposition"]
    assert disposition.startswith('attachment; filename="__.wav"')
    assert unquote(disposition.split("filename*=UTF-8''")[1]) == "振动.wav"


NAMES = [(b"nul\x00byte.wav", "nul_byte.wav"),
         (b"../../etc/passwd.wav", "passwd.wav"), (b"tab\tdel\x7f.wav", "tab_del_.wav")]


def test_filename_with_control_characters(client, keys, asset) -> None:
    for seed, (raw_name, stored) in enumerate(NAMES):
        wav = variant(synthetic_wav(0.0, 0), seed)  # other bytes each: not a duplicate of the one before
        body, ctype = _raw_multipart(raw_name, wav)
        r = client.post(f"/api/v1/assets/{asset['id']}/records", content=body,
                        headers={**h(keys["write"]), "Content-Type": ctype})
        assert r.status_code == 201, r.text
        record = r.json()
        assert record["filename"] == stored
        assert unquote(record["original_filename"]) == raw_name.decode()  # the name as sent, kept as data
        got = _download(client, keys, record["id"])
        assert got.content == wav and got.headers["content-disposition"] == f'attachment; filename="{stored}"'
        assert client.get(f"/api/v1/records/{record['id']}", headers=h(keys["read"])).json()["filename"] == stored


def test_filename_with_a_line_break_is_a_malformed_form(client, keys, asset) -> None:
    """A bare LF inside a part's header breaks the header's framing (RFC 7578 headers end in CR LF):
    the multipart parser refuses it as malformed, so the form is refused whole and nothing is stored."""
    body, ctype = _raw_multipart(b"line\nbreak.wav", synthetic_wav(0.0, 0))
    r = client.post(f"/api/v1/assets/{asset['id']}/records", content=body,
                    headers={**h(keys["write"]), "Content-Type": ctype})
    assert "multipart body is malformed" in _problem(r, 422)
    assert _count(client, keys, asset) == 0


def test_filename_helpers() -> None:
    assert safe_filename("") == safe_filename(None) == "upload"
    assert safe_filename("a" * 400 + ".wav").endswith(".wav") and len(safe_filename("a" * 400 + ".wav")) == 255
    assert safe_filename("C:\\data\\rec.csv") == "rec.csv"
    assert escaped_filename("50%\nx") == "50%25%0Ax" and unquote(escaped_filename("50%\nx")) == "50%\nx"
    assert content_disposition('say "hi".wav') == "attachment; filename=\"say _hi_.wav\"; filename*=UTF-8''say%20%22hi%22.wav"
