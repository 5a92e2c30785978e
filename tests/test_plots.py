"""Figures are drawn headless, and what they draw is the solution file's data."""

import json

import numpy as np
import pytest

from flipnlp.methods import Method
from flipnlp.plots.run_figures import (
    FIGURES,
    MEANINGFUL_SPEED_MPS,
    active_intervals,
    derived,
    figure_controls,
    figure_history,
    figure_states,
    figure_trajectory,
    flip_interval,
    load_run,
    plot_run,
)

from helpers import run_cli, run_python


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    result = run_cli("solve", "--case", "1", "--adam-iterations", "300", "--no-plots", "--out", str(out))
    assert result.returncode == 0, result.stderr
    return out


def _line(fig, gid):
    lines = [line for ax in fig.axes for line in ax.get_lines() if line.get_gid() == gid]
    assert len(lines) == 1, gid
    return lines[0]


def test_importing_flipnlp_leaves_matplotlib_and_torch_alone():
    code = (
        "import sys, matplotlib; matplotlib.use('svg'); import flipnlp, flipnlp.plots.run_figures; flipnlp.plot_run; "
        "print(matplotlib.get_backend(), 'torch' in sys.modules)"
    )
    result = run_python(code)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["svg", "False"]  # a notebook's backend survives; torch only when asked for
    bare = run_python(
        "import sys, flipnlp; print(sorted(m for m in ('matplotlib', 'torch', 'scipy') if m in sys.modules))"
    )
    assert bare.stdout.strip() == "[]"


def test_plot_writes_every_figure(run_dir):
    written = plot_run(run_dir)
    assert {p.name for p in written} == {f"{n}.{ext}" for n in FIGURES for ext in ("png", "svg")}
    assert all(p.stat().st_size > 10_000 for p in written)


def test_controls_figure_draws_the_file_data(run_dir):
    runs = load_run(run_dir)
    assert set(runs) == {Method.IPOPT_WARM, Method.ADAM}  # report.json names the warm start as the reference
    fig = figure_controls(runs)
    for method, d in runs.items():
        key = method.slug
        thrust = _line(fig, f"thrust-{key}")
        np.testing.assert_allclose(thrust.get_xdata(), d["t"])
        np.testing.assert_allclose(thrust.get_ydata()[:-1], np.asarray(d["thrust"]) / 1e3)
        np.testing.assert_allclose(_line(fig, f"gimbal_cmd-{key}").get_ydata()[:-1], np.degrees(d["gimbal_cmd"]))
        np.testing.assert_allclose(_line(fig, f"vy-{key}").get_ydata(), d["vy"])


def test_trajectory_and_states_draw_the_file_data(run_dir):
    runs = load_run(run_dir)
    fig = figure_trajectory(runs)
    ipopt, adam = runs[Method.IPOPT_WARM], runs[Method.ADAM]
    path = _line(fig, "path-ipopt_warm")
    np.testing.assert_allclose(path.get_xdata(), ipopt["x"])
    np.testing.assert_allclose(path.get_ydata(), ipopt["y"])
    assert path.get_color() == Method.IPOPT_WARM.color and path.get_label() == Method.IPOPT_WARM.legend
    states = figure_states(runs)
    np.testing.assert_allclose(_line(states, "mass-adam").get_ydata(), np.asarray(adam["mass"]) / 1e3)
    np.testing.assert_allclose(_line(states, "pitch-ipopt_warm").get_ydata(), np.degrees(ipopt["theta"]))


def test_solve_writes_figures_by_default_and_plot_command_works(tmp_path):
    out = tmp_path / "run"
    result = run_cli("solve", "--case", "1", "--no-adam", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert (out / "trajectory.png").exists() and (out / "controls.png").exists()
    again = run_cli("plot", str(out))
    assert again.returncode == 0 and "states.svg" in again.stdout
    assert json.loads((out / "solution_ipopt.json").read_text())["method"].startswith("ipopt")


def test_plot_or_animate_of_an_empty_directory_is_a_one_line_error(tmp_path):
    for command in ("plot", "animate"):
        result = run_cli(command, str(tmp_path))
        assert result.returncode == 2 and "no solution_ipopt.json" in result.stderr
        assert len(result.stderr.strip().splitlines()) == 1 and "plot:" not in result.stderr  # not another command's


def test_trajectory_marks_start_pad_and_flip(run_dir):
    runs = load_run(run_dir)
    fig = figure_trajectory(runs)
    ipopt = runs[Method.IPOPT_WARM]
    start = _line(fig, "start")
    assert (start.get_xdata()[0], start.get_ydata()[0]) == (ipopt["x"][0], ipopt["y"][0])
    pad, target = _line(fig, "pad"), ipopt["case"]["target"]["position_m"]
    # the CG ends on the target, the upright vehicle's base 50 - 30 = 20 m under it on the pad
    np.testing.assert_allclose(pad.get_ydata(), target[1] - 20.0, rtol=0, atol=1e-9)
    assert (_line(fig, "target").get_xdata()[0], _line(fig, "target").get_ydata()[0]) == tuple(target)
    k0, k1 = flip_interval(ipopt)
    np.testing.assert_allclose(_line(fig, "flip-ipopt_warm").get_xdata(), ipopt["x"][k0 : k1 + 1])
    flip_s, dt_s = ipopt["t"][k1] - ipopt["t"][k0], ipopt["t"][1] - ipopt["t"][0]
    # the drawn nodes bracket the report's dense measurement to within one interval at each end
    assert abs(flip_s - ipopt["verification"]["flip_time_s"]) < dt_s
    assert len(fig.axes) == 1  # no secondary L_ref axes


def test_states_mask_angle_of_attack_where_slow(run_dir):
    d = load_run(run_dir)[Method.IPOPT_WARM]
    speed = np.hypot(d["vx"], d["vy"])
    x = derived(d)
    assert np.all(np.isnan(x["alpha_deg"][speed < MEANINGFUL_SPEED_MPS]))
    assert np.all(np.isfinite(x["alpha_deg"][speed >= MEANINGFUL_SPEED_MPS]))
    assert np.isnan(x["reduced_frequency"][-1])  # touchdown at 0.1 m/s


def test_convergence_has_no_empty_adam_panel(run_dir):
    runs = load_run(run_dir)
    assert len(figure_history(runs).axes) == 3  # Adam loss, Adam miss, Ipopt
    only_ipopt = {m: d for m, d in runs.items() if m.is_ipopt}
    fig = figure_history(only_ipopt)
    assert len(fig.axes) == 1 and fig.axes[0].get_ylabel() == "infeasibility [-]"


def test_controls_figure_marks_the_optimum_on_its_bounds(run_dir):
    runs = load_run(run_dir)
    ipopt = runs[Method.IPOPT_WARM]
    v = ipopt["case"]["vehicle"]
    thrust_kn = np.asarray(ipopt["thrust"]) / 1e3
    lo, hi = v["throttle_min"] * v["thrust_max_n"] / 1e3, v["thrust_max_n"] / 1e3
    on = active_intervals(thrust_kn, lo, hi)
    assert on["upper"].sum() >= 10 and on["lower"].sum() >= 5  # the late full burn and the coast (K = 90)
    assert not np.any(on["upper"] & on["lower"])
    fig = figure_controls(runs)
    band = _line(fig, "active-thrust-ipopt_warm-upper")
    assert set(band.get_ydata()) == {hi}
    first = int(np.argmax(on["upper"]))
    np.testing.assert_allclose(band.get_xdata(), ipopt["t"][first : first + 2])
    # the bands follow the file's active set (from the multipliers), which agrees with the values here
    assert ipopt["active_bounds"]["throttle_max"] == on["upper"].tolist()
    pad = _line(fig, "active-pad-ipopt_warm")
    assert pad.get_xdata()[-1] == pytest.approx(ipopt["t"][-1])  # touchdown sits on the pad floor
