"""One case of bench_solver.py, run in its own process so that its CPU time is its own: the 15-state
analysis curve (service/analysis/pipeline.py ``analysis_curve``) of a preset or a gear file, printed
as JSON. Imports only what main's tree also has, so PYTHONPATH=<other tree> measures that tree."""

from __future__ import annotations

import json
import sys
import time


def main() -> None:
    source = sys.argv[1]
    t0 = time.process_time()
    from twin.errors import TwinError
    from service.analysis.twin_views import resolve
    from service.analysis.pipeline import analysis_curve
    from service.errors import ServiceError

    out: dict = {"source": source}
    try:
        ctx = resolve(None, source) if source.endswith(".json") else resolve(source)
        try:  # the build's cost estimate at creation (not in main's tree before it)
            from service.analysis.pipeline import build_estimate
            from twin.feasibility import build_cost_check
        except ImportError:
            pass
        else:
            t1 = time.process_time()
            estimate = build_estimate(ctx)
            check = build_cost_check(estimate, 60.0)
            out.update(predicted_cpu_s=estimate.cpu_s, estimate_cpu_s=time.process_time() - t1,
                       contact_loss_solves=estimate.contact_loss_solves, solves=estimate.solves,
                       estimate_refuses=check.level == "refuse", estimate_message=check.message)
            print(json.dumps(out), flush=True)  # the estimate, should the build be stopped at the cap
        if "--estimate-only" in sys.argv:
            return
        if "--skip-over" in sys.argv and out.get("predicted_cpu_s", 0.0) > float(sys.argv[sys.argv.index("--skip-over") + 1]):
            out.update(ok=False, skipped=True, cpu_s=time.process_time() - t0)
            print(json.dumps(out))
            return
        t2 = time.process_time()
        curve, _, _ = analysis_curve(ctx, None)
        out["build_cpu_s"] = time.process_time() - t2
        out.update(ok=True, mesh_hz=float(curve.mesh_hz), torques_nm=[float(t) for t in curve.torque_nm],
                   h1_first_last=[float(curve.amplitudes[0, 0]), float(curve.amplitudes[0, -1])])
    except (TwinError, ServiceError) as exc:  # SpecError and GeometryError are TwinErrors
        out.update(ok=False, refused=f"{type(exc).__name__}: {exc}")
    out["cpu_s"] = time.process_time() - t0
    print(json.dumps(out))


if __name__ == "__main__":
    main()
