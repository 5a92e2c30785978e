"""Case 3's ``objective.switch_altitude_reference_m``: the switch altitude of the public example's initial guess.

The Starship-flip example (SCPToolbox.jl, ``definition.jl``, ``starship_initial_guess``) normalises its
switch-altitude reward by the altitude where its guess ends the flip: a bang-bang gimbal (+10° for
``t_s = sqrt(Δθ / α)``, −10° for as long, then 0) at the minimum three-engine thrust, with
``α = l_cg T_min3 sin δ_max / J`` and Δθ from 90° to −10° of tilt, flown with drag but no aerodynamic
torque at constant mass, until v_y ≥ −10 m/s (5000 RK4 steps over 2 t_s + 10 s). This re-does that
in the example's frame (tilt from the vertical), with its numbers, and prints the altitude.

    python benchmarks/case3_switch_reference.py        # 247.66 m after 6.46 s
"""

from __future__ import annotations

import numpy as np

G0, MASS, RADIUS, LENGTH = 9.81, 120e3, 4.5, 50.0
L_CG, INERTIA = 0.4 * LENGTH, MASS * (6 * RADIUS**2 + LENGTH**2) / 12
DRAG = 1.2 * MASS * G0 / 85.0**2  # kg/m
THRUST, GIMBAL, LAG, ISP = 3 * 880e3, np.radians(10.0), 0.05, 330.0
TILT_START, TILT_SWITCH, SWITCH_VY = np.radians(90.0), np.radians(-10.0), -10.0


def main() -> None:
    alpha = L_CG / INERTIA * THRUST * np.sin(GIMBAL)
    half = np.sqrt((TILT_START - TILT_SWITCH) / alpha)

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        tilt, v, lagged = x[4], x[2:4], x[7]
        command = GIMBAL if t <= half else (-GIMBAL if t <= 2 * half else 0.0)
        lateral, axis = np.array([np.cos(tilt), np.sin(tilt)]), np.array([-np.sin(tilt), np.cos(tilt)])
        thrust = THRUST * (-np.sin(command) * lateral + np.cos(command) * axis)
        accel = (thrust - DRAG * np.linalg.norm(v) * v) / MASS + np.array([0.0, -G0])
        torque = -L_CG * THRUST * np.sin(command)
        return np.concatenate([v, accel, [x[5], torque / INERTIA, -THRUST / (ISP * G0), (command - lagged) / LAG]])

    t = np.linspace(0.0, 2 * half + 10.0, 5000)
    x = np.array([100.0, 600.0, 0.0, -85.0, TILT_START, 0.0, 0.0, GIMBAL])
    for k in range(t.size - 1):
        h, tk = t[k + 1] - t[k], t[k]
        k1 = rhs(tk, x)
        k2 = rhs(tk + h / 2, x + h / 2 * k1)
        k3 = rhs(tk + h / 2, x + h / 2 * k2)
        k4 = rhs(tk + h, x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if x[3] >= SWITCH_VY:
            print(f"switch altitude {x[1]:.2f} m after {t[k + 1]:.2f} s (tilt {np.degrees(x[4]):.1f} deg)")
            return
    print("no switch: v_y never reached -10 m/s")


if __name__ == "__main__":
    main()
