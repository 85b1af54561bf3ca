"""Benchmark: the nonlinear periodic solver (Newton shooting, back-side contact, bounded marching)
on light loads and on any gearbox, against main's solver in the same run.

(a) The two-stage spur rig (32/80 then 48/64, m 1.5 mm, b 12 mm, 1800 rpm; gear file at 5 N m) at
    2.5, 5 and 50 N m: ``gearwatch twin curves --depths-um 0,5,10,20 --torque-nm T --json``, CPU
    seconds of the process (bound 60 s), finite amplitudes changing with depth; main's tree on the
    same command, stopped at ``--cap`` CPU seconds.
(b) The 15-state analysis curve (``analysis_curve``: ANALYSIS_DEPTHS_UM, 9 torque nodes + 6
    alternatives) of the paper's gearbox, the rig and the 24 generated gearboxes
    (benchmarks/gearbox_generator.py), each in its own process, CPU seconds (bound 60 s) or the
    reason the twin refuses it; stopped at ``--cap`` CPU seconds.
(c) main's solver on the paper's analysis curve and on the rig's ``twin curves`` (the cases where
    it finishes within the cap).

Each case is a child process (CPU time from resource.getrusage of the child, RLIMIT_CPU as the cap).

    .venv/bin/python benchmarks/bench_solver.py [--main /work/main] [--cap 90] [--jobs 2]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_section  # noqa: E402
from gearbox_generator import SEED, generated_gearboxes, rig  # noqa: E402

HERE = Path(__file__).resolve().parent
TREE = HERE.parent
BOUND_S = 60.0
RIG_TORQUES_NM = (2.5, 5.0, 50.0)


def run_timed(args: list[str], tree: Path, cap_s: float) -> tuple[float, int, str, str]:
    """(child CPU seconds, exit code, stdout, stderr) of ``python args`` with ``tree`` on the path,
    the child timed by its own rusage (fork + wait4) and stopped at ``cap_s`` CPU seconds."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        pid = os.fork()
        if pid == 0:  # child
            try:
                os.chdir(tree)
                resource.setrlimit(resource.RLIMIT_CPU, (int(cap_s), int(cap_s) + 5))
                os.dup2(fo.fileno(), 1)
                os.dup2(fe.fileno(), 2)
                os.execve(sys.executable, [sys.executable, *args], env)
            finally:
                os._exit(127)
        _, status, usage = os.wait4(pid, 0)
        fo.seek(0)
        fe.seek(0)
        code = os.waitstatus_to_exitcode(status)
        return usage.ru_utime + usage.ru_stime, code, fo.read(), fe.read()


def rig_curves(tree: Path, gear_file: Path, cap_s: float) -> list[dict]:
    rows = []
    for t in RIG_TORQUES_NM:
        cpu, code, out, err = run_timed(["-m", "service.cli", "twin", "curves", "--gear-file", str(gear_file),
                                         "--depths-um", "0,5,10,20", "--torque-nm", f"{t:g}", "--json"], tree, cap_s)
        row = {"torque_nm": t, "cpu_s": cpu, "code": code}
        if code == 0:
            payload = json.loads(out)
            row["amplitudes"] = payload["amplitudes"]
            row["solver"] = payload.get("solver", "")
            row["periodic"] = payload.get("periodic")
        else:
            row["error"] = "stopped at the CPU cap" if code < 0 else (err.strip().splitlines() or ["?"])[-1]
        print(f"{tree.name}: rig {t:g} N m {cpu:.1f} s code {code}", file=sys.stderr, flush=True)
        rows.append(row)
    return rows


def analysis_case(tree: Path, source: str, cap_s: float, skip_over_s: float | None = None) -> dict:
    extra = [] if skip_over_s is None else ["--skip-over", f"{skip_over_s:g}"]
    cpu, code, out, err = run_timed([str(HERE / "_solver_case.py"), source, *extra], tree, cap_s)
    lines = out.strip().splitlines()
    if code == 0 and lines:
        row = json.loads(lines[-1])
    else:
        row = {**(json.loads(lines[0]) if lines else {}), "source": source, "ok": False,
               "error": f"stopped at the {cap_s:.0f} s CPU cap" if code < 0 else (err.strip().splitlines() or ["?"])[-1]}
    row["cpu_s"] = cpu
    print(f"{tree.name}: {Path(source).stem} {cpu:.1f} s {row.get('refused') or row.get('error') or 'built'}",
          file=sys.stderr, flush=True)
    return row


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--main", type=Path, default=Path("/work/main"), help="the baseline tree (main)")
    parser.add_argument("--cap", type=float, default=75.0, help="CPU seconds after which a case is stopped")
    parser.add_argument("--main-cap", type=float, default=60.0, help="the same for main's tree")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--main-generated", type=int, default=0, help="generated gearboxes also run on main")
    parser.add_argument("--raw", type=Path, default=None, help="keep every case's row here (JSON)")
    parser.add_argument("--skip-over", type=float, default=None,
                        help="a case estimated over this many CPU seconds is refused at creation and not built")
    parser.add_argument("--keep", type=Path, default=None,
                        help="a --raw file of an earlier run of the same trees: its finished cases are taken as they are")
    parser.add_argument("--no-main-rig", action="store_true", help="main's rig curves are not run")
    parser.add_argument("--cases", default=None,
                        help="comma-separated case names (paper-gb2-stage1, gen-03-..., rig-...; a prefix such as gen-03 "
                             "will do): only these in (b), in this order (main runs the first 1 + --main-generated)")
    parser.add_argument("--estimates-only", type=Path, default=None,
                        help="a --raw file of an earlier run: only the estimates again (this tree), then the section")
    args = parser.parse_args()

    work = Path(tempfile.mkdtemp(prefix="gearwatch-bench-solver-"))
    files = []
    for box in generated_gearboxes() + [rig(5.0)]:
        path = work / f"{box['name']}.json"
        path.write_text(json.dumps(box, indent=2), encoding="utf-8")
        files.append((box, path))
    rig_file = files[-1][1]

    cases = ["paper-gb2-stage1"] + [str(p) for _, p in files]
    if args.cases:
        wanted = [w.strip() for w in args.cases.split(",") if w.strip()]
        rank = {c: min((k for k, w in enumerate(wanted) if Path(c).stem.startswith(w)), default=None) for c in cases}
        cases = sorted((c for c in cases if rank[c] is not None), key=lambda c: rank[c])  # in the order asked
    desc = {str(p): b["description"] for b, p in files}
    desc["paper-gb2-stage1"] = "the paper's gearbox (59/13 helical, 491.6 N m), the baseline"
    lock = threading.Lock()
    futures: dict[str, list] = {}

    def publish() -> None:  # the section after every finished case, so a stopped run leaves its table
        with lock:
            write_section(SUBSET_SECTION if args.cases else SECTION, render(args, futures, desc))

    if args.estimates_only is not None:
        raw = json.loads(args.estimates_only.read_text())
        for group, rows in raw.items():
            futures[group] = [_Done(r) for r in rows]
        for f in futures["new"]:
            again = analysis_estimate(TREE, f.row["source"], work)
            f.row.update({k: v for k, v in again.items() if k in ESTIMATE_FIELDS})
        publish()
        print(render(args, futures, desc))
        return
    kept = json.loads(args.keep.read_text()) if args.keep is not None else {}
    kept_by = {(g, Path(r["source"]).name): r for g, rows in kept.items() for r in rows if isinstance(r, dict)}

    def case(group: str, tree: Path, c: str, cap: float, skip: float | None = None):
        row = kept_by.get((group, Path(c).name))
        if row is not None:
            return _Done({**row, "source": c})
        return pool.submit(analysis_case, tree, c, cap, skip)

    with ThreadPoolExecutor(args.jobs) as pool:  # this tree's cases are queued first, main's after them
        futures["rig_new"] = ([_Done(kept["rig_new"][0])] if kept.get("rig_new") else
                              [pool.submit(rig_curves, TREE, rig_file, args.cap)])
        futures["new"] = [case("new", TREE, c, args.cap, args.skip_over) for c in cases]
        futures["rig_old"] = ([_Done(kept["rig_old"][0])] if kept.get("rig_old") else
                              [] if args.no_main_rig else [pool.submit(rig_curves, args.main, rig_file, args.main_cap)])
        futures["old"] = [case("old", args.main, c, args.main_cap) for c in cases[:1 + args.main_generated]]
        for group in futures.values():
            for f in group:
                if not isinstance(f, _Done):
                    f.add_done_callback(lambda _: publish())
    publish()
    if args.raw is not None:
        args.raw.write_text(json.dumps({k: [f.result() for f in v] for k, v in futures.items()}))
    print(render(args, futures, desc))


ESTIMATE_FIELDS = ("predicted_cpu_s", "estimate_cpu_s", "contact_loss_solves", "solves", "estimate_refuses",
                   "estimate_message")


class _Done:
    """A finished case read back from a --raw file (the face of a done future)."""

    def __init__(self, row) -> None:
        self.row = row

    def done(self) -> bool:
        return True

    def exception(self) -> None:
        return None

    def result(self):
        return self.row


def analysis_estimate(tree: Path, source: str, work: Path) -> dict:
    """The estimate alone of one case (``_solver_case.py --estimate-only``), the gear file by name in ``work``."""
    path = source if not source.endswith(".json") else str(work / Path(source).name)
    _, code, out, err = run_timed([str(HERE / "_solver_case.py"), path, "--estimate-only"], tree, 60.0)
    lines = out.strip().splitlines()
    return json.loads(lines[0]) if code == 0 and lines else {}


SECTION = "Light-load solver: Newton shooting, back-side contact, any gearbox (bench_solver.py)"
#: a run of some of the cases (--cases) keeps the every-case table above and writes its own
SUBSET_SECTION = "Light-load solver: continuation among the points, the rig and the cases refused for cost (bench_solver.py --cases)"


def _done(group: list) -> list:
    return [f.result() if f.done() and f.exception() is None else None for f in group]


def render(args: argparse.Namespace, futures: dict[str, list], desc: dict[str, str]) -> str:
    def amps(row: dict) -> str:
        if "amplitudes" not in row:
            return row.get("error", "")
        a = row["amplitudes"]
        return "; ".join(f"h{k + 1} " + "/".join(f"{v:.3g}" for v in a[k]) for k in range(len(a)))

    new = _done(futures.get("new", []))
    old = [r for r in _done(futures.get("old", [])) if r is not None]
    rig_new = (_done(futures.get("rig_new", [])) or [None])[0]
    rig_old = (_done(futures.get("rig_old", [])) or [None])[0]
    finished = sum(r is not None for r in new)
    flags = (("" if args.skip_over is None else f" --skip-over {args.skip_over:g}")
             + (" --no-main-rig" if args.no_main_rig else "") + ("" if args.keep is None else " --keep RAW")
             + ("" if args.estimates_only is None else " --estimates-only RAW")
             + ("" if not args.cases else f" --cases {args.cases}")
             + ("" if not args.main_generated else f" --main-generated {args.main_generated}"))
    lines = [f"Command: `nice -n 10 .venv/bin/python benchmarks/bench_solver.py --cap {args.cap:g} --main-cap "
             f"{args.main_cap:g} --jobs {args.jobs}{flags}` (baseline: main's tree {args.main} in the same run; CPU seconds "
             f"of each child process, user + system, and the build's own process time; cases stopped at {args.cap:g} s "
             f"CPU, main's at {args.main_cap:g} s). "
             + ("" if finished == len(new) else f"**In progress: {finished} of {len(new)} analysis curves done.**"), "",
             "### (a) The spur rig: `gearwatch twin curves --gear-file rig.json --depths-um 0,5,10,20 --torque-nm T`", "",
             "| torque | new CPU s | within 60 s | periodic | main CPU s | amplitudes at 0/5/10/20 um (m/s^2), new |",
             "|---|---|---|---|---|---|"]
    if rig_new is not None:
        for r_new, r_old in zip(rig_new, rig_old or [None] * len(rig_new)):
            old_s = "" if r_old is None else (f"{r_old['cpu_s']:.1f}" + ("" if r_old["code"] == 0 else f" ({r_old.get('error', '')})"))
            lines.append(f"| {r_new['torque_nm']:g} N m | {r_new['cpu_s']:.1f} | "
                         f"{'yes' if r_new['code'] == 0 and r_new['cpu_s'] <= BOUND_S else 'NO'} | {r_new.get('periodic')} | "
                         f"{old_s} | {amps(r_new)} |")
    else:
        lines.append("| (not finished) | | | | | |")
    lines += ["", "### (b) The 15-state analysis curve (15 depths x (9 torque nodes + 6 alternatives)), and the estimate at creation", "",
              f"Generated gearboxes: `benchmarks/gearbox_generator.py`, seed {SEED}. \"predicted\": `twin.feasibility.estimate_build` "
              "(its own CPU in brackets; a gearbox it puts over 60 s is refused at creation, 422); \"built\": the "
              "analysis curve's own process time (whole child process in brackets).", "",
              "| case | description | predicted CPU s | verdict at creation | built CPU s | build | main CPU s |",
              "|---|---|---|---|---|---|---|"]
    old_by = {r["source"]: r for r in old}
    by_name = {Path(k).name: v for k, v in desc.items()}
    within = refused = over = 0
    ratios = []
    for r in new:
        if r is None:
            continue
        name = Path(r["source"]).stem if r["source"].endswith(".json") else r["source"]
        pred = r.get("predicted_cpu_s")
        pred_s = "" if pred is None else f"{pred:.1f} ({r.get('estimate_cpu_s', 0):.2f})"
        verdict = ("refused: " + r.get("estimate_message", "")) if r.get("estimate_refuses") else "accepted"
        built_s = r.get("build_cpu_s")
        if r.get("skipped"):
            ok = False
            build = f"not built (estimated over {args.skip_over:g} s: refused at creation)"
        elif r.get("ok"):
            ok = r["cpu_s"] <= BOUND_S
            build = f"built{'' if ok else ' — OVER 60 s'}"
        elif "refused" in r:
            ok = False
            build = f"not built: {r['refused']}"
        else:
            ok = False
            build = f"NOT BUILT: {r.get('error', '')}"
        if r.get("estimate_refuses"):
            refused += 1
        elif ok:
            within += 1
        else:
            over += 1
        if pred is not None and r.get("ok"):
            ratios.append(pred / r["cpu_s"])
        built_txt = (f"{built_s:.1f} ({r['cpu_s']:.1f})" if built_s is not None else
                     "" if r.get("skipped") else f"> {r['cpu_s']:.1f}")
        o = old_by.get(r["source"])
        old_s = "" if o is None else (f"{o['cpu_s']:.1f}" if o.get("ok") else f"{o['cpu_s']:.1f} ({o.get('refused') or o.get('error')})")
        lines.append(f"| {name} | {desc.get(r['source']) or by_name.get(Path(r['source']).name, '')} | {pred_s} | {verdict} | {built_txt} | {build} | {old_s} |")
    lines += ["", f"- Of {finished} cases: {within} accepted and built within 60 s CPU, {refused} refused at creation by "
              f"the estimate, {over} accepted but over the bound or not built."]
    if ratios:
        lines.append(f"- Predicted / actual CPU of the built cases: {min(ratios):.2f} to {max(ratios):.2f} "
                     f"(median {sorted(ratios)[len(ratios) // 2]:.2f}).")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
