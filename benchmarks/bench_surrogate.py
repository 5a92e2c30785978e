"""Evaluation time per call (value + Jacobian) of the surrogate: CasADi export vs torch.

Usage: python benchmarks/bench_surrogate.py [--calls 2000]

Both evaluate the shipped MLP at one angle of attack per call, value and the
3×2 Jacobian with respect to (sin α, cos α): CasADi through one SX function
returning both, torch through ``torch.func.jacrev`` with the value as aux.
Medians over ``--calls`` calls, measured side by side in this run.
"""

from __future__ import annotations

import argparse
import statistics
import time

import casadi as ca
import numpy as np
import torch
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from flipnlp.model.mlp import casadi_function, load_weights
from flipnlp.model.surrogate import SURROGATE_DIR
from flipnlp.training.fit import TorchMlp


def timed(fn, calls: int) -> float:
    samples = []
    for i in range(calls):
        t0 = time.perf_counter()
        fn(i)
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=2000)
    args = parser.parse_args()
    weights, meta = load_weights(SURROGATE_DIR)
    alphas = np.radians(np.random.default_rng(0).uniform(0, 360, args.calls))
    x = ca.SX.sym("x", 2)
    out = casadi_function(weights)(x[0], x[1])
    value_and_jac = ca.Function("vj", [x], [out, ca.jacobian(out, x)])
    model = TorchMlp(weights)

    def torch_call(i):
        v = torch.tensor([np.sin(alphas[i]), np.cos(alphas[i])])

        def f(v):
            y = model(v[0:1], v[1:2]).squeeze(-1)
            return y, y

        return torch.func.jacrev(f, has_aux=True)(v)

    casadi_s = timed(lambda i: value_and_jac([np.sin(alphas[i]), np.cos(alphas[i])]), args.calls)
    torch_s = timed(torch_call, args.calls)
    table = Table(title=f"surrogate {meta['widths']} {meta['activation']}: value + Jacobian, one angle per call")
    for col in ("", "median per call [µs]", "vs CasADi"):
        table.add_column(escape(col), justify="right")
    table.add_row("CasADi SX export", f"{1e6 * casadi_s:.1f}", "1x")
    table.add_row("torch (jacrev)", f"{1e6 * torch_s:.1f}", f"{torch_s / casadi_s:.1f}x")
    Console(width=110).print(table)


if __name__ == "__main__":
    main()
