"""Neural-ODE (torchdiffeq adjoint) versus vanilla autograd: memory, time, agreement.

Usage: python benchmarks/bench_neural_ode.py [--nodes 90 180 360 720 1440] [--mae-iterations 100]

For each K, one loss+gradient evaluation per route runs in a fresh
subprocess, which reports its time (median of ``--repeats``) and its peak
resident memory above the baseline measured just before the first
evaluation (Linux VmHWM − VmRSS). Then Adam runs ``--mae-iterations``
iterations by both routes from the same start at the smallest K, and the
mean absolute difference of controls (in % of range) and states (in % of
each state's range over the trajectory) is printed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

import numpy as np
from rich.console import Console
from rich.markup import escape
from rich.table import Table


def _status_kib(field: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field):
                return int(line.split()[1])
    raise RuntimeError(field)


def measure(route: str, nodes: int, repeats: int) -> dict:
    """Run inside a subprocess: time and peak memory of one loss+gradient."""
    from flipnlp import build_problem, load_case, with_overrides
    from flipnlp.problem import simple_initial_guess
    from flipnlp.solvers.adam import loss_and_grad
    from flipnlp.solvers.adam_settings import AdamSettings
    from flipnlp.solvers.loss import raw_from_controls

    problem = build_problem(with_overrides(load_case(1), nodes=nodes))
    f = loss_and_grad(problem, AdamSettings.from_case(problem, grad=route))
    z = raw_from_controls(simple_initial_guess(problem)[1], problem)
    import torchdiffeq  # noqa: F401  (imported by the adjoint's first call: not part of its tape)

    baseline = _status_kib("VmRSS:")
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f(z)
        times.append(time.perf_counter() - t0)
    return {"time_s": statistics.median(times), "peak_mib": (_status_kib("VmHWM:") - baseline) / 1024}


def adam_agreement(nodes: int, iterations: int) -> dict:
    from flipnlp import build_problem, load_case, with_overrides
    from flipnlp.solvers.adam import run_adam
    from flipnlp.solvers.adam_settings import AdamSettings

    problem = build_problem(with_overrides(load_case(1), nodes=nodes))
    out = {}
    for route in ("torch", "adjoint"):
        out[route] = run_adam(problem, AdamSettings.from_case(problem, iterations=iterations, grad=route))
    v, a = out["torch"], out["adjoint"]
    control_mae = 100 * np.mean(np.abs(v.controls - a.controls), axis=1) / problem.control_range
    span = np.ptp(v.states, axis=1)
    span[span == 0] = 1.0
    state_mae = 100 * np.mean(np.abs(v.states - a.states), axis=1) / span
    return {
        "control_mae_pct": control_mae.tolist(),
        "state_mae_pct": state_mae.tolist(),
        "time_s": {k: r.solve_time_s for k, r in out.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--nodes", type=int, nargs="+", default=[90, 180, 360, 720, 1440])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--mae-iterations", type=int, default=100)
    parser.add_argument("--measure", nargs=3, metavar=("ROUTE", "K", "REPEATS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:
        route, k, repeats = args.measure
        print(json.dumps(measure(route, int(k), int(repeats))))
        return
    table = Table(title="One loss+gradient evaluation, case 1, C_D = 1.0 (fresh process each)")
    for col in (
        "K",
        "vanilla [s]",
        "adjoint [s]",
        "time adjoint/vanilla",
        "vanilla peak [MiB]",
        "adjoint peak [MiB]",
        "memory vanilla/adjoint",
    ):
        table.add_column(escape(col), justify="right")
    for k in args.nodes:
        r = {}
        for route in ("torch", "adjoint"):
            cmd = [sys.executable, __file__, "--measure", route, str(k), str(args.repeats)]
            r[route] = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout)
        v, a = r["torch"], r["adjoint"]
        table.add_row(
            str(k),
            f"{v['time_s']:.3f}",
            f"{a['time_s']:.3f}",
            f"{a['time_s'] / v['time_s']:.2f}x",
            f"{v['peak_mib']:.1f}",
            f"{a['peak_mib']:.1f}",
            f"{v['peak_mib'] / max(a['peak_mib'], 0.1):.1f}x",
        )
    Console(width=140).print(table)
    agreement = adam_agreement(min(args.nodes), args.mae_iterations)
    names = ("x", "y", "theta", "vx", "vy", "omega", "mass", "gimbal")
    print(f"Adam, {args.mae_iterations} iterations from the same start, K = {min(args.nodes)}: adjoint vs vanilla")
    print("  control MAE [% of range]: throttle {:.3g}, gimbal {:.3g}".format(*agreement["control_mae_pct"]))
    print(
        "  state MAE [% of range]:   "
        + ", ".join(f"{n} {m:.3g}" for n, m in zip(names, agreement["state_mae_pct"], strict=True))
    )
    print("  time [s]: vanilla {torch:.1f}, adjoint {adjoint:.1f}".format(**agreement["time_s"]))


if __name__ == "__main__":
    main()
