"""Compare what two checkouts of gearwatch answer: the CLI's output and the API's answers on one
scripted run, each checkout imported in its own interpreter (``PYTHONPATH`` set to it).

A refactoring that keeps behaviour gives identical dumps. What changes from run to run whatever
the code (wall-clock stamps, durations, temporary paths, the code version) is taken out first; the
rest is compared byte for byte, and the first differences are printed.

    .venv/bin/python benchmarks/compare_answers.py --old ../gearwatch-before --new .
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

#: Keys whose values are clocks, durations or versions: different on every run of the same code
#: (a report's period ends when it is made).
VOLATILE = {"created_at", "updated_at", "generated_at", "analysed_at", "started_at", "finished_at", "expires_at",
            "code_version", "elapsed_s", "last_seen", "next_run_at", "period_end", "to", "marked_at", "judges_from"}
VOLATILE_ENDINGS = ("_ms",)

#: CLI runs compared (besides every command's --help).
CLI_RUNS = (
    ("twin", "geometry", "--preset", "paper-gb2-stage1", "--json"),
    ("twin", "geometry", "--preset", "paper-gb2-stage1", "--convention", "paper"),
    ("twin", "lubrication", "--preset", "paper-gb2", "--stage", "2", "--json"),
    ("twin", "wear", "--hours", "180,360,540,720", "--json"),
    ("twin", "wear", "--hours", "180,360"),
    ("twin", "stiffness", "--hours", "0,360"),
    ("twin", "params", "--json"),
    ("twin", "geometry", "--preset", "no-such-gearbox"),
)


def _cli(checkout: Path, *args: str) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": str(checkout), "COLUMNS": "100", "NO_COLOR": "1"}
    p = subprocess.run([sys.executable, "-c", "from service.cli import main; main()", *args], cwd=checkout, env=env,
                       capture_output=True, text=True, timeout=600)
    return {"args": list(args), "code": p.returncode, "stdout": p.stdout, "stderr": p.stderr}


def _commands(help_text: str) -> list[str]:
    """The sub-command names of a typer --help page (its 'Commands' box)."""
    names, inside = [], False
    for line in help_text.splitlines():
        if "Commands" in line and line.lstrip().startswith(("╭", "+")):
            inside = True
            continue
        if inside:
            if line.lstrip().startswith(("╰", "+")):
                break
            word = line.strip("│| ").split(" ")[0]
            if word:
                names.append(word)
    return names


def dump(checkout: Path, work: Path) -> dict[str, Any]:
    out: dict[str, Any] = {"help": {}, "cli": [], "api": []}
    top = _cli(checkout, "--help")
    out["help"]["gearwatch"] = top
    for name in _commands(top["stdout"]):
        sub = _cli(checkout, name, "--help")
        out["help"][name] = sub
        for inner in _commands(sub["stdout"]):
            out["help"][f"{name} {inner}"] = _cli(checkout, name, inner, "--help")
    out["cli"] = [_cli(checkout, *args) for args in CLI_RUNS]
    records = work / "records"
    records.mkdir(parents=True, exist_ok=True)
    for depth, seed in ((0.0, 1), (6.0, 2), (12.0, 3)):
        wav = records / f"d{depth:g}.wav"
        out["cli"].append(_cli(checkout, "simulate", "--depth-um", f"{depth:g}", "--duration", "10", "--seed", str(seed),
                               "--out", str(wav), "--json"))
    for wav in ("d6.wav", "d12.wav"):
        out["cli"].append(_cli(checkout, "analyze", str(records / wav), "--preset", "paper-gb2-stage1",
                               "--baseline", str(records / "d0.wav"), "--json"))
        out["cli"].append(_cli(checkout, "analyze", str(records / wav), "--preset", "paper-gb2-stage1"))
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    p = subprocess.run([sys.executable, __file__, "--api-flow", str(work), str(records)], cwd=checkout, env=env,
                       capture_output=True, text=True, timeout=1200)
    if p.returncode != 0:
        raise SystemExit(f"the API flow failed in {checkout}:\n{p.stderr[-4000:]}")
    out["api"] = json.loads(p.stdout)
    return _normalised(out, [str(work), str(checkout)])


def api_flow(work: Path, records: Path) -> list[dict[str, Any]]:
    """One asset's life over the API, in-process, on a fresh SQLite database: create, a baseline,
    two records, then every read a client or the dashboard makes."""
    from fastapi.testclient import TestClient

    from db.migrate import upgrade
    from service.access.keys import create_key
    from service.app import create_app
    from service.settings import Settings

    from _storage_sessions import sessions_of

    settings = Settings(data_dir=work / "data", cache_dir=work / "cache", database_url=f"sqlite:///{work / 'gw.db'}",
                        analysis_workers=0, wear_table_profile_cells=8, wear_table_width_cells=6,
                        wear_table_speed_factors=[1.0], wear_table_torque_factors=[0.75, 1.0, 1.25],
                        wear_table_depth_um=30.0)
    upgrade(settings.database)
    sessions = sessions_of(settings)
    with sessions() as s:
        key = create_key(s, "compare", "admin")
    sessions.kw["bind"].dispose()
    hk = {"X-API-Key": key}
    seen: list[dict[str, Any]] = []

    def keep(method: str, path: str, r) -> None:
        body: Any
        try:
            body = r.json()
        except ValueError:
            body = r.text if "html" not in r.headers.get("content-type", "") else f"<html {len(r.text)} chars>"
        seen.append({"request": f"{method} {path}", "status": r.status_code, "body": body})

    # a Host the service answers (``testserver``, the test client's own, is refused with a 400)
    with TestClient(create_app(settings), base_url="http://localhost", client=("127.0.0.1", 50000)) as c:
        r = c.post("/api/v1/assets", json={"name": "gb2", "preset": "paper-gb2-stage1"}, headers=hk)
        keep("POST", "/api/v1/assets", r)
        aid = r.json()["id"]
        for i, (name, extra) in enumerate((("d0.wav", {"baseline_depth_um": "0"}), ("d6.wav", {"operating_hours": "300"}),
                                           ("d12.wav", {"operating_hours": "600"}))):
            data = {"recorded_at": f"2026-0{i + 1}-01T08:00:00Z", **extra}
            with open(records / name, "rb") as fh:
                r = c.post(f"/api/v1/assets/{aid}/records", files={"file": (name, fh.read())}, data=data, headers=hk)
            keep("POST", f"/api/v1/assets/{aid}/records {name}", r)
        with open(records / "d6.wav", "rb") as fh:
            r = c.post(f"/api/v1/assets/{aid}/records", files={"file": ("again.wav", fh.read())}, headers=hk)
        keep("POST", "duplicate", r)
        r = c.post(f"/api/v1/assets/{aid}/records", files={"file": ("x.bin", b"\x00junk" * 50)}, headers=hk)
        keep("POST", "junk", r)
        for path in (f"/api/v1/assets/{aid}", f"/api/v1/assets/{aid}/records", "/api/v1/records/2", "/api/v1/records/3",
                     "/api/v1/records/3/plot", f"/api/v1/assets/{aid}/trend?metric=wear_depth_um&bucket=day",
                     f"/api/v1/assets/{aid}/wear-rate", "/api/v1/fleet/health", "/api/v1/alarms", "/api/v1/events",
                     f"/api/v1/assets/{aid}/twin/curve", "/api/v1/assets?limit=5", "/api/v1/keys", "/api/v1/nope"):
            keep("GET", path, c.get(path, headers=hk))
        r = c.post(f"/api/v1/assets/{aid}/reports", headers=hk)
        keep("POST", "report", r)
        if r.status_code < 300:
            rid = r.json()["id"]
            keep("GET", "report json", c.get(f"/api/v1/reports/{rid}", headers={**hk, "Accept": "application/json"}))
        for path in ("/", f"/assets/{aid}", "/records/3"):
            keep("GET", path, c.get(path, headers=hk))
    return seen


def _normalised(value: Any, paths: list[str]) -> Any:
    if isinstance(value, dict):
        return {k: ("<volatile>" if k in VOLATILE or k.endswith(VOLATILE_ENDINGS) else _normalised(v, paths)) for k, v in value.items()}
    if isinstance(value, list):
        return [_normalised(v, paths) for v in value]
    if isinstance(value, str):
        for p in paths:
            value = value.replace(p, "<dir>")
        return value
    return value


def _differences(a: Any, b: Any, where: str = "") -> list[str]:
    if type(a) is not type(b):
        return [f"{where}: {a!r:.200} != {b!r:.200}"]
    if isinstance(a, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                out.append(f"{where}.{k}: only in {'new' if k in b else 'old'}")
            else:
                out += _differences(a[k], b[k], f"{where}.{k}")
        return out
    if isinstance(a, list):
        if len(a) != len(b):
            return [f"{where}: {len(a)} items != {len(b)} items"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _differences(x, y, f"{where}[{i}]")]
    return [] if a == b else [f"{where}: {a!r:.300} != {b!r:.300}"]


def main() -> None:
    if len(sys.argv) == 4 and sys.argv[1] == "--api-flow":
        print(json.dumps(api_flow(Path(sys.argv[2]), Path(sys.argv[3]))))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", type=Path, required=True, help="checkout of the release before")
    ap.add_argument("--new", type=Path, default=Path(__file__).resolve().parents[1], help="checkout to compare")
    ap.add_argument("--keep", type=Path, help="write both dumps here")
    args = ap.parse_args()
    dumps = {}
    for side in ("old", "new"):
        with tempfile.TemporaryDirectory(prefix=f"gearwatch-compare-{side}-") as tmp:
            dumps[side] = dump(getattr(args, side).resolve(), Path(tmp))
    if args.keep:
        args.keep.mkdir(parents=True, exist_ok=True)
        for side, d in dumps.items():
            (args.keep / f"{side}.json").write_text(json.dumps(d, indent=1, sort_keys=True))
    diffs = _differences(dumps["old"], dumps["new"])
    n_help = len(dumps["new"]["help"])
    print(f"compared {n_help} help pages, {len(dumps['new']['cli'])} CLI runs, {len(dumps['new']['api'])} API answers: "
          f"{'identical' if not diffs else f'{len(diffs)} differences'}")
    for d in diffs[:40]:
        print(" ", d)
    sys.exit(1 if diffs else 0)


if __name__ == "__main__":
    main()
