"""Benchmark: the CPU cost of an asset's analysis curve over its torque range (the 15-state curve of
``service.analysis.pipeline.analysis_curve``: its depths x (9 torque nodes + 6 parameter
alternatives)) for the paper's gearbox, this tree against a baseline tree in the same run.

Each build is a child process with the tree on its path (``--main-src``: the baseline, e.g. main's
checkout), the trees alternating over ``--repeats`` rounds; the figure is the build's own process
time (``time.process_time`` around ``analysis_curve``), with its split into the wear states, the worn
stiffness with the excitations, and the dynamics (the pipeline's calls timed where they are made).
The children's curves are compared: the largest relative difference of every amplitude (nominal,
torque nodes, alternatives, every position).

    nice -n 10 .venv/bin/python benchmarks/bench_curve_cost.py --main-src /work/main [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_section  # noqa: E402

TREE = Path(__file__).resolve().parent.parent
TITLE = "Twin: the cost of an asset's analysis curve (bench_curve_cost.py)"
CASE = "paper-gb2-stage1"
TARGET_CPU_S = 5.0


def child(out_path: str) -> None:
    """Build the case's analysis curve in this process and write its timings (JSON on stdout) and
    amplitudes (``out_path``, npz)."""
    import numpy as np

    import service.analysis.pipeline as pipeline
    from service.analysis.twin_views import resolve

    split = {"wear_states": 0.0, "excitations_while_carrying": 0.0, "twin_curves": 0.0}

    def timed(name):
        inner = getattr(pipeline, name)

        def call(*args, **kwargs):
            t0 = time.process_time()
            try:
                return inner(*args, **kwargs)
            finally:
                split[name] += time.process_time() - t0
        return call

    for name in split:
        setattr(pipeline, name, timed(name))
    ctx = resolve(CASE)
    t0 = time.process_time()
    curve, _, _ = pipeline.analysis_curve(ctx, None)
    build = time.process_time() - t0
    arrays = {}
    for i, c in enumerate((curve, *curve.more)):
        arrays[f"amplitudes_{i}"] = c.amplitudes
        arrays[f"torque_amplitudes_{i}"] = c.torque_amplitudes
        arrays[f"alternatives_{i}"] = c.alternatives
    np.savez(out_path, depth_um=curve.depth_um, **arrays)
    print(json.dumps({"build_cpu_s": build, "process_cpu_s": time.process_time(), "split": split,
                      "states": int(curve.depth_um.size), "h1_first_last": [float(curve.amplitudes[0, 0]),
                                                                            float(curve.amplitudes[0, -1])]}))


def run_child(tree: Path, out_path: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONDONTWRITEBYTECODE": "1"}  # leave the trees as they are
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", out_path], cwd=tree, env=env,
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"the build in {tree} failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def largest_difference(a_path: str, b_path: str) -> tuple[float, str]:
    """The largest relative difference over every amplitude array of two builds, and where."""
    import numpy as np

    a, b = np.load(a_path), np.load(b_path)
    if sorted(a.files) != sorted(b.files):
        return float("inf"), f"different arrays: {sorted(a.files)} / {sorted(b.files)}"
    worst, where = 0.0, ""
    for name in a.files:
        x, y = a[name], b[name]
        if x.shape != y.shape:
            return float("inf"), f"{name}: shapes {x.shape} / {y.shape}"
        rel = float(np.max(np.abs(x - y) / np.maximum(np.abs(x), 1e-300))) if x.size else 0.0
        if rel >= worst:
            worst, where = rel, name
    return worst, where


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--main-src", type=Path, required=False, help="the baseline tree (e.g. main's checkout)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--no-write", action="store_true", help="print, do not write RESULTS.md")
    args = ap.parse_args()
    if args.child:
        child(args.child)
        return
    trees = {"this tree": TREE}
    if args.main_src:
        trees = {"baseline (--main-src)": args.main_src.resolve(), **trees}
    runs: dict[str, list[dict]] = {name: [] for name in trees}
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            order = list(trees) if r % 2 == 0 else list(reversed(trees))
            for name in order:
                out = str(Path(tmp) / f"{len(runs[name])}-{name[:4]}.npz")
                res = run_child(trees[name], out)
                res["npz"] = out
                runs[name].append(res)
                print(f"round {r + 1} {name}: build {res['build_cpu_s']:.2f} s CPU "
                      + ", ".join(f"{k} {v:.2f}" for k, v in res["split"].items()), flush=True)
        this = runs["this tree"]
        repeat_diff = max(largest_difference(this[0]["npz"], x["npz"])[0] for x in this)
        base_diff = (largest_difference(runs["baseline (--main-src)"][0]["npz"], this[0]["npz"])
                     if args.main_src else None)
    load_after = os.getloadavg()[0]
    median = lambda xs: sorted(xs)[len(xs) // 2]  # noqa: E731
    rows = []
    for name, rs in runs.items():
        b = [x["build_cpu_s"] for x in rs]
        sp = {k: median([x["split"][k] for x in rs]) for k in rs[0]["split"]}
        rows.append(f"| {name} | {median(b):.2f} | {', '.join(f'{x:.2f}' for x in b)} | "
                    f"{median([x['process_cpu_s'] for x in rs]):.2f} | {sp['wear_states']:.2f} | "
                    f"{sp['excitations_while_carrying']:.2f} | {sp['twin_curves']:.2f} | "
                    f"{rs[0]['h1_first_last'][0]:.7g} / {rs[0]['h1_first_last'][1]:.7g} |")
    new = median([x["build_cpu_s"] for x in this])
    lines = [
        f"Command: `nice -n 10 .venv/bin/python benchmarks/bench_curve_cost.py --repeats {args.repeats}"
        + (" --main-src DIR`" if args.main_src else "`")
        + f" (DIR: {args.main_src}, the baseline in the same run). The paper's gearbox ({CASE}), its analysis curve "
        f"(`analysis_curve`: {this[0]['states']} wear states x (9 torque nodes + 6 parameter alternatives)), each "
        f"build a child process, the trees alternating over {args.repeats} rounds; CPU seconds: the build's process "
        f"time, median of the rounds. Machine load average {load_before:.1f} before, {load_after:.1f} after "
        "(2 cores shared with other work).",
        "",
        "| tree | build CPU s (median) | rounds | whole process CPU s | wear states | worn stiffness + excitations | "
        "dynamics (twin_curves) | h1 at the first / last state (m/s^2) |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]
    if args.main_src:
        base = median([x["build_cpu_s"] for x in runs["baseline (--main-src)"]])
        lines.append(f"**This tree: {new:.2f} s CPU, {base / new:.1f}x faster than the baseline's {base:.2f} s; "
                     f"target < {TARGET_CPU_S:g} s: {'met' if new < TARGET_CPU_S else 'NOT met'}.** Largest relative "
                     f"difference of any amplitude from the baseline's curve: {base_diff[0]:.1e} ({base_diff[1]}); "
                     f"between this tree's rounds: {repeat_diff:.1e}.")
    else:
        lines.append(f"**This tree: {new:.2f} s CPU; target < {TARGET_CPU_S:g} s: "
                     f"{'met' if new < TARGET_CPU_S else 'NOT met'}.**")
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        write_section(TITLE, body)


if __name__ == "__main__":
    main()
