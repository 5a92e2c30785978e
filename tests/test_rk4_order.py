"""The RK4 map converges with order 4 (after diffrax's test_ode_order)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flipnlp.model.backends import numpy_ops
from flipnlp.model.dynamics import dynamics, rk4_step


@pytest.mark.parametrize(
    ("gimbal_cmd", "powers"),
    [
        (0.0, range(3, 8)),  # gimbal lag at rest: the rigid-body modes alone
        (0.1, range(7, 11)),  # lag excited: asymptotic only once h << T_d (h = 23 ms .. 3 ms)
    ],
)
def test_rk4_log_error_slope_is_four(problem1, gimbal_cmd, powers):
    p = problem1.params
    u = np.array([0.7, gimbal_cmd])
    horizon = 3.0 / problem1.scales.time_s  # 3 s of flight
    f = lambda x, u: dynamics(x, u, p, numpy_ops)  # noqa: E731
    exact = solve_ivp(lambda _t, x: f(x, u), (0, horizon), problem1.x0, method="DOP853", rtol=3e-14, atol=1e-15)
    reference = exact.y[:, -1]
    steps = np.array([2**k for k in powers])
    errors = [np.max(np.abs(rk4_step(f, problem1.x0, u, horizon, substeps=n) - reference)) for n in steps]
    slope = np.polyfit(np.log(horizon / steps), np.log(errors), 1)[0]
    assert abs(slope - 4.0) < 0.15, (slope, errors)
