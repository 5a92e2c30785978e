"""Figures (matplotlib): SI units on every axis, the methods of a run (Adam, Ipopt, PTR) overlaid.

Importing this module leaves matplotlib's backend alone (inline figures in a
notebook keep working); the CLI selects the headless Agg backend itself.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from flipnlp.errors import InputError
from flipnlp.io.run_dir import FIGURE_NAMES, OTHER_METHODS, add_files, read_solution, run_files
from flipnlp.methods import Method
from flipnlp.plots.style import BOUND, method_style, save
from flipnlp.verification import flip_nodes


def load_run(run_dir: Path) -> dict[Method, dict]:
    """The solution files of a run directory by method (those the run wrote).

    ``solution_adam.json`` is :attr:`Method.ADAM`, ``solution_ptr.json`` :attr:`Method.PTR`;
    ``solution_ipopt.json`` is the run's reference optimum, warm or cold as its ``report.json`` says (cold
    when it does not). With a ``run.json`` only the files it lists are read (a stray
    file of another run is never overlaid); every file goes through
    :func:`flipnlp.io.run_dir.read_solution` (one-line errors).
    """
    run_dir = Path(run_dir)
    listed = {p.name for p in run_files(run_dir)}
    out = {}
    if "solution_ipopt.json" in listed:
        out[reference_method(run_dir)] = read_solution(run_dir / "solution_ipopt.json")
    for method in OTHER_METHODS:
        if f"solution_{method.slug}.json" in listed:
            out[method] = read_solution(run_dir / f"solution_{method.slug}.json")
    if not out:
        raise InputError(f"{run_dir}: no solution_ipopt.json or solution_adam.json (is it a flipnlp solve run?)")
    return out


def reference_method(run_dir: Path) -> Method:
    """Which Ipopt run ``solution_ipopt.json`` holds, from ``report.json`` (cold when unknown)."""
    try:
        return Method(json.loads((Path(run_dir) / "report.json").read_text())["reference"])
    except (OSError, ValueError, KeyError, TypeError):
        return Method.IPOPT_COLD


def _steps(t, u):
    """A zero-order-hold control as x, y for ``drawstyle='steps-post'``."""
    u = np.asarray(u, float)
    return np.asarray(t, float), np.append(u, u[-1])


MEANINGFUL_SPEED_MPS = 5.0  # below it (the last metres of touchdown) α and ω L / 2|v| are ratios of noise


def derived(data: dict) -> dict:
    """Engine torque [N m], angle of attack [deg] and reduced frequency [-] from a solution file.

    The angle of attack and the reduced frequency are NaN (not drawn) where the speed is below
    :data:`MEANINGFUL_SPEED_MPS`.
    """
    case = data["case"]
    arm = case["vehicle"]["engine_from_nose_m"] - case["vehicle"]["cg_from_nose_m"]
    gimbal = np.asarray(data["gimbal"][:-1])
    vx, vy, theta = (np.asarray(data[k], float) for k in ("vx", "vy", "theta"))
    speed = np.hypot(vx, vy)
    slow = speed < MEANINGFUL_SPEED_MPS
    alpha = np.degrees(np.arctan2(vy, vx) - theta) % 360.0
    reduced = np.abs(np.asarray(data["omega"], float)) * case["vehicle"]["length_m"] / (2.0 * np.maximum(speed, 1e-9))
    return {
        "engine_torque_nm": arm * np.asarray(data["thrust"]) * np.sin(gimbal),
        "alpha_deg": np.where(slow, np.nan, alpha),
        "reduced_frequency": np.where(slow, np.nan, reduced),
    }


def flip_interval(data: dict) -> tuple[int, int] | None:
    """Node indices where the flip starts and ends, measured as the report measures it."""
    case = data["case"]
    band, start, end = case["flip"]["pitch_band_deg"], case["initial"]["pitch_deg"], case["target"]["pitch_deg"]
    return flip_nodes(np.asarray(data["theta"], float), start, end, band)


def _each(runs: dict):
    """``(slug, data, style)`` for each method present, Ipopt first (Adam drawn on top)."""
    for method in sorted(Method, key=lambda m: not m.is_ipopt):
        if method in runs:
            yield method.slug, runs[method], method_style(method)


ACTIVE_FRACTION = 1e-4  # a control within this fraction of its range from a bound is drawn as "on the bound"


def active_intervals(values: np.ndarray, lower: float, upper: float) -> dict[str, np.ndarray]:
    """Which intervals sit on the lower and on the upper bound (within :data:`ACTIVE_FRACTION` of the range)."""
    values, tol = np.asarray(values, float), ACTIVE_FRACTION * (upper - lower)
    return {"lower": values <= lower + tol, "upper": values >= upper - tol}


def _mark_active(ax, t, values, lower, upper, color, gid, active: dict | None = None):
    """Shade the intervals on a bound, in the bound's band: Ipopt's active set from its multipliers
    (``active``: ``{"lower": mask, "upper": mask}``) when the file has one, else from the values."""
    t = np.asarray(t, float)
    masks = {side: np.asarray(m, bool) for side, m in active.items()} if active else None
    for side, on in (masks or active_intervals(values, lower, upper)).items():
        level = lower if side == "lower" else upper
        for k in np.nonzero(on)[0]:
            ax.plot([t[k], t[k + 1]], [level, level], color=color, lw=5, alpha=0.35, solid_capstyle="butt",
                    gid=f"{gid}-{side}" if k == np.nonzero(on)[0][0] else None)  # fmt: skip


def _active(data: dict, control: str) -> dict | None:
    """A solution file's active set of one control as ``{"lower", "upper"}`` masks, if it has one."""
    bounds = data.get("active_bounds")
    return {"lower": bounds[f"{control}_min"], "upper": bounds[f"{control}_max"]} if bounds else None


def _phase_switches(ax, runs: dict, label: bool = False) -> None:
    """Dotted vertical lines where a phased solution switches phase, named at the top (``label``)."""
    for key, d, style in _each(runs):
        for ph in d.get("phases", [])[1:]:
            ax.axvline(ph["start_s"], color=style["color"], ls=":", lw=1.1, gid=f"switch-{key}-{ph['name']}")
            if label:
                ax.annotate(f" {ph['name']} →", (ph["start_s"], 1.0), xycoords=("data", "axes fraction"),
                            va="top", fontsize=7, color=style["color"])  # fmt: skip


def _phase_thrust_bounds(ax, d: dict) -> bool:
    """A phased solution's thrust range per phase (engines × one engine's) as dotted steps; False without phases."""
    phases, v = d.get("phases", []), d["case"]["vehicle"]
    if not phases:
        return False
    for ph, table in zip(phases, d["case"]["phase"], strict=True):
        for fraction in (v["throttle_min"], v["throttle_max"]):
            level = table["engines"] * fraction * v["thrust_max_n"] / 1e3
            ax.plot([ph["start_s"], ph["end_s"]], [level, level], **BOUND)
    return True


def figure_controls(runs: dict):
    """Like Fig. 4(a)/6(a): thrust, gimbal, horizontal and vertical velocity; the optimum's active
    bounds (throttle at 25 % or 100 %, gimbal at ±10°) drawn as bands on the bound lines."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    any_case = next(iter(runs.values()))["case"]["vehicle"]
    t_max_kn = any_case["thrust_max_n"] / 1e3
    lo_kn, hi_kn = any_case["throttle_min"] * t_max_kn, any_case["throttle_max"] * t_max_kn
    g_max = any_case["gimbal_max_deg"]
    ax = axes[0, 0]
    phased = False
    for key, d, style in _each(runs):
        thrust = np.asarray(d["thrust"]) / 1e3
        ax.plot(*_steps(d["t"], thrust), drawstyle="steps-post", gid=f"thrust-{key}", **style)
        phased = _phase_thrust_bounds(ax, d) or phased
        if key != Method.ADAM.slug and not phased:
            active = _active(d, "throttle")
            _mark_active(ax, d["t"], thrust, lo_kn, hi_kn, style["color"], f"active-thrust-{key}", active)
    for level, text in ((lo_kn, f"{100 * any_case['throttle_min']:.0f} % (min)"), (hi_kn, "100 % (max)")):
        if phased:  # each phase's own range, drawn above
            break
        ax.axhline(level, **BOUND)
        ax.annotate(text, (1.0, level), xycoords=("axes fraction", "data"), xytext=(-4, 3),
                    textcoords="offset points", ha="right", fontsize=7, color="0.35")  # fmt: skip
    ax.set_ylabel("thrust [kN]")
    ax = axes[0, 1]
    for key, d, style in _each(runs):
        command = np.degrees(d["gimbal_cmd"])
        ax.plot(*_steps(d["t"], command), drawstyle="steps-post", gid=f"gimbal_cmd-{key}", **style)
        ax.plot(d["t"], np.degrees(d["gimbal"]), color=style["color"], lw=0.8, alpha=0.7, gid=f"gimbal-{key}")
        if key != Method.ADAM.slug:
            active = _active(d, "gimbal")
            _mark_active(ax, d["t"], command, -g_max, g_max, style["color"], f"active-gimbal-{key}", active)
    for level in (-g_max, g_max):
        ax.axhline(level, **BOUND)
    ax.set_ylabel("gimbal command and actual [deg]")
    for ax, key, name in ((axes[1, 0], "vx", "horizontal velocity"), (axes[1, 1], "vy", "vertical velocity")):
        for run, d, style in _each(runs):
            ax.plot(d["t"], d[key], gid=f"{key}-{run}", **style)
        ax.set_ylabel(f"{name} [m/s]")
        ax.set_xlabel("time [s]")
    for run, d, style in _each(runs):
        on_pad = np.asarray(d.get("active_bounds", {}).get("pad", []), bool)
        if on_pad.any():  # the height floor active at these nodes (from the multipliers)
            t, vy = np.asarray(d["t"])[on_pad], np.asarray(d["vy"])[on_pad]
            axes[1, 1].plot(t, vy, "v", color=style["color"], ms=6, label="on the pad floor", gid=f"active-pad-{run}")
            axes[1, 1].legend(fontsize=7, loc="lower right")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
        _phase_switches(ax, runs, label=ax is axes[0, 0])
    axes[0, 0].legend(fontsize=8, loc="center right")
    fig.suptitle(
        "Controls (steps: commands, thin: actual gimbal, dotted: hard bounds, bands: the optimum on a bound) "
        "and velocities",
        fontsize=10,
    )
    fig.tight_layout()
    return fig


def pad_height(case: dict) -> float:
    """Where the pad is drawn [m]: under the base of the vehicle in the target's attitude, its CG on the target
    (positions are the CG's, docs/model.md "Conventions")."""
    v, target = case["vehicle"], case["target"]
    base = v["length_m"] - v["cg_from_nose_m"]
    return target["position_m"][1] - base * math.sin(math.radians(target["pitch_deg"]))


def _poses(x: np.ndarray, y: np.ndarray, count: int) -> np.ndarray:
    """Node indices about evenly spaced along the path (not in time: no pile-up near touchdown)."""
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    return np.unique(np.searchsorted(arc, np.linspace(0.0, arc[-1], count)))


def figure_trajectory(runs: dict, poses: int = 16):
    """Like Fig. 4(b)/6(b): the x–y path, the vehicle drawn at ``poses`` points evenly spaced along it,
    the flip (pitch between the start and end bands) drawn bold, the start and the pad marked."""
    fig, ax = plt.subplots(figsize=(7.5, 9))
    for key, d, style in _each(runs):
        v = d["case"]["vehicle"]
        x, y, theta = (np.asarray(d[k], float) for k in ("x", "y", "theta"))
        nose, base = v["cg_from_nose_m"], v["length_m"] - v["cg_from_nose_m"]
        ax.plot(x, y, gid=f"path-{key}", **style)
        flip = flip_interval(d)
        if flip is not None:
            k0, k1 = flip
            t = np.asarray(d["t"], float)
            ax.plot(x[k0 : k1 + 1], y[k0 : k1 + 1], color=style["color"], lw=6, alpha=0.25, solid_capstyle="round",
                    label=f"{style['label'].split()[0]} flip, {t[k1] - t[k0]:.1f} s", gid=f"flip-{key}")  # fmt: skip
        chosen = _poses(x, y, poses)
        for k in chosen:
            e = np.array([np.cos(theta[k]), np.sin(theta[k])])
            tip, tail = np.array([x[k], y[k]]) + nose * e, np.array([x[k], y[k]]) - base * e
            ax.plot([tail[0], tip[0]], [tail[1], tip[1]], color=style["color"], lw=2.4, alpha=0.55,
                    solid_capstyle="round")  # fmt: skip
            ax.plot(*tail, "s", color=style["color"], ms=3)
        ax.plot(x[chosen], y[chosen], "o", color=style["color"], ms=3.5, gid=f"cg-{key}")
    first = next(iter(runs.values()))
    (tx, ty), (sx, sy) = first["case"]["target"]["position_m"], (first["x"][0], first["y"][0])
    ax.plot(sx, sy, marker="o", mfc="white", mec="k", ms=9, ls="none", label="start", gid="start")
    half, ground = 0.6 * first["case"]["vehicle"]["length_m"], pad_height(first["case"])
    ax.plot([tx - half, tx + half], [ground, ground], color="k", lw=3, label="landing pad", gid="pad")
    ax.plot(tx, ty, marker="+", color="k", ms=9, ls="none", label="target (the CG's)", gid="target")
    _glide_slope_and_switches(ax, runs, (tx, ty))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.07), ncol=3, frameon=False)
    ax.set_title("Trajectory (vehicle drawn along the path; dot: CG, square: base)", fontsize=10)
    fig.tight_layout()
    return fig


def _glide_slope_and_switches(ax, runs: dict, pad: tuple[float, float]) -> None:
    """A phased case's glide-slope cone over the pad (the widest any phase has) and each path's phase switches."""
    first = next(iter(runs.values()))
    slopes = [table["glide_slope_deg"] for table in first["case"].get("phase", []) if table["glide_slope_deg"] > 0]
    if slopes:
        top = max(max(d["y"]) for d in runs.values()) - pad[1]
        run = np.tan(np.radians(max(slopes))) * top
        ax.plot([pad[0] - run, pad[0], pad[0] + run], [pad[1] + top, pad[1], pad[1] + top], color="0.45", ls="--",
                lw=1, label=f"glide slope {max(slopes):g}° from the vertical", gid="glide-slope")  # fmt: skip
    for key, d, style in _each(runs):
        for ph in d.get("phases", [])[1:]:
            k = ph["first_node"]
            ax.plot(d["x"][k], d["y"][k], "D", color=style["color"], ms=7, mfc="white",
                    label=f"switch to {ph['name']} ({d['y'][k]:.0f} m)", gid=f"switch-{key}-{ph['name']}")  # fmt: skip


def figure_states(runs: dict):
    """Like Fig. 5/7: engine torque, mass, pitch, pitch rate, angle of attack, reduced frequency."""
    fig, axes = plt.subplots(3, 2, figsize=(11, 9), sharex=True)
    panels = [
        ("engine torque [MN m]", lambda d, x: _steps(d["t"], x["engine_torque_nm"] / 1e6), "steps-post"),
        ("mass [t]", lambda d, x: (d["t"], np.asarray(d["mass"]) / 1e3), "default"),
        ("pitch [deg]", lambda d, x: (d["t"], np.degrees(d["theta"])), "default"),
        ("pitch rate [deg/s]", lambda d, x: (d["t"], np.degrees(d["omega"])), "default"),
        ("angle of attack [deg]", lambda d, x: (d["t"], x["alpha_deg"]), "default"),
        ("reduced frequency ω L / (2|v|) [-]", lambda d, x: (d["t"], x["reduced_frequency"]), "default"),
    ]
    for ax, (name, series, drawstyle) in zip(axes.flat, panels, strict=True):
        for key, d, style in _each(runs):
            ax.plot(*series(d, derived(d)), drawstyle=drawstyle, gid=f"{name.split(' [')[0]}-{key}", **style)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
        _phase_switches(ax, runs)
    dry = next(iter(runs.values()))["case"]["vehicle"]["mass_dry_kg"] / 1e3
    axes[0, 1].axhline(dry, **BOUND)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    return fig


def figure_history(runs: dict):
    """Convergence: Adam's loss and its terminal miss (each on its own axes), Ipopt's infeasibilities, PTR's
    defect, step and virtual control.

    Panels only for the methods the run has (no empty Adam panel after ``--no-adam``).
    """
    ipopt = next((runs[m] for m in runs if m.is_ipopt), None)
    has_ipopt = ipopt is not None and bool(ipopt["history"].get("inf_pr"))
    has_ptr = Method.PTR in runs and bool(runs[Method.PTR]["history"].get("step"))
    panels = (2 if Method.ADAM in runs else 0) + (1 if has_ipopt else 0) + (1 if has_ptr else 0)
    fig, axes = plt.subplots(1, max(panels, 1), figsize=(5.2 * max(panels, 1), 4), squeeze=False)
    axes = list(axes[0])
    if Method.ADAM in runs:
        h = runs[Method.ADAM]["history"]
        it = np.arange(len(h["loss"]))
        loss_ax, miss_ax = axes.pop(0), axes.pop(0)
        loss_ax.semilogy(it, h["loss"], color=Method.ADAM.color, gid="adam-loss")
        loss_ax.set_ylabel("loss (objective + penalties) [-]")
        loss_ax.set_title("Adam: loss", fontsize=10)
        miss_ax.semilogy(it, h["position_error_m"], color="0.25", gid="adam-miss")
        miss_ax.set_ylabel("terminal position miss of the rollout [m]")
        miss_ax.set_title("Adam: terminal miss", fontsize=10)
        for ax in (loss_ax, miss_ax):
            ax.set_xlabel("Adam iteration")
    if has_ipopt:
        h, ax = ipopt["history"], axes.pop(0)
        ax.semilogy(h["inf_pr"], "o-", ms=3, label="primal (constraint violation)", gid="ipopt-inf_pr")
        ax.semilogy(h["inf_du"], "s-", ms=3, label="dual (optimality)", gid="ipopt-inf_du")
        ax.set_xlabel("Ipopt iteration")
        ax.set_ylabel("infeasibility [-]")
        ax.xaxis.get_major_locator().set_params(integer=True)
        ax.set_title("Ipopt", fontsize=10)
        ax.legend(fontsize=8)
    if has_ptr:
        h, ax = runs[Method.PTR]["history"], axes.pop(0)
        it = np.arange(1, len(h["step"]) + 1)
        ax.semilogy(it, h["defect"], "o-", ms=3, label="largest defect of the dynamics", gid="ptr-defect")
        ax.semilogy(it, h["step"], "s-", ms=3, label="largest step / its variable's range", gid="ptr-step")
        ax.semilogy(it, np.maximum(h["virtual_control"], 1e-16), "^-", ms=3, label="virtual control ‖ν‖₁",
                    gid="ptr-virtual-control")  # fmt: skip
        ax.set_xlabel("PTR iteration (one convex subproblem each)")
        ax.set_ylabel("[-] (non-dimensional)")
        ax.xaxis.get_major_locator().set_params(integer=True)
        ax.set_title("PTR", fontsize=10)
        ax.legend(fontsize=8)
    for ax in fig.axes:
        ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return fig


FIGURES = dict(zip(FIGURE_NAMES, (figure_controls, figure_trajectory, figure_states, figure_history), strict=True))


def plot_run(run_dir: Path, formats=("png", "svg")) -> list[Path]:
    """Write every figure of a run directory in ``formats`` and return the paths.

    With two or more CPUs (and ``fork``), a second process draws half of the
    figures meanwhile: drawing is most of a short run's wall time.
    """
    runs = load_run(run_dir)
    names = list(FIGURES)
    helper = len(os.sched_getaffinity(0)) > 1 and "fork" in multiprocessing.get_all_start_methods()
    if not helper:
        written = _draw_figures(runs, names, run_dir, formats)
    else:
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork")) as pool:
            theirs = pool.submit(_draw_figures, runs, names[1::2], run_dir, formats)
            written = _draw_figures(runs, names[::2], run_dir, formats) + theirs.result()
    written.sort(key=lambda path: names.index(path.stem))  # in FIGURES' order, whoever drew them
    add_files(run_dir, written)
    return written


def _draw_figures(runs: dict, names: list[str], run_dir: Path, formats) -> list[Path]:
    return [path for name in names for path in save(FIGURES[name](runs), Path(run_dir) / name, formats)]


def figure_compare(runs: dict[str, dict]):
    """Several runs' optima overlaid (named by their run directories): path, thrust and pitch."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    colors = plt.get_cmap("tab10").colors
    for (name, d), color in zip(runs.items(), colors, strict=False):
        axes[0].plot(d["x"], d["y"], color=color, lw=1.8, label=name, gid=f"path-{name}")
        axes[1].plot(*_steps(d["t"], np.asarray(d["thrust"]) / 1e3), drawstyle="steps-post", color=color, lw=1.5)
        axes[2].plot(d["t"], np.degrees(d["theta"]), color=color, lw=1.5)
    target = next(iter(runs.values()))["case"]["target"]["position_m"]
    axes[0].plot(*target, marker="*", color="k", ms=12, ls="none", label="landing target")
    axes[0].set_aspect("equal", adjustable="datalim")
    labels = (("x [m]", "y [m]"), ("time [s]", "thrust [kN]"), ("time [s]", "pitch [deg]"))
    for ax, (xlabel, ylabel) in zip(axes, labels, strict=True):
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower right")
    fig.suptitle("Ipopt optima of the compared runs")
    fig.tight_layout()
    return fig


def animate_run(run_dir: Path, out: Path, fps: int = 15) -> Path:
    """The reference optimum as an animation (GIF, or MP4 when ``out`` ends so and ffmpeg exists):
    the vehicle, its thrust (drawn from the base, length ∝ thrust) and the path flown so far."""
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

    runs = load_run(run_dir)
    method = next((m for m in runs if m.is_ipopt), Method.ADAM)
    d = runs[method]
    v = d["case"]["vehicle"]
    x, y, theta = (np.asarray(d[k], float) for k in ("x", "y", "theta"))
    thrust = np.append(np.asarray(d["thrust"], float), 0.0) / v["thrust_max_n"]
    gimbal = np.asarray(d["gimbal"], float)
    nose, base = v["cg_from_nose_m"], v["length_m"] - v["cg_from_nose_m"]
    tx, ty = d["case"]["target"]["position_m"]
    pad = 1.2 * v["length_m"]
    xlim = (min(x.min(), tx) - pad, max(x.max(), tx) + pad)
    ylim = (min(y.min(), ty) - pad, y.max() + pad)
    ratio = (xlim[1] - xlim[0]) / (ylim[1] - ylim[0])
    fig, ax = plt.subplots(figsize=(max(4.5, 7.5 * ratio + 1.5), 8), layout="constrained")
    ax.plot(x, y, color="0.8", lw=1)
    ground = pad_height(d["case"])
    ax.plot([tx - 0.6 * v["length_m"], tx + 0.6 * v["length_m"]], [ground, ground], color="k", lw=3)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    (flown,) = ax.plot([], [], color=method.color, lw=1.5)
    (body,) = ax.plot([], [], color="0.2", lw=5, solid_capstyle="round")
    (flame,) = ax.plot([], [], color="#e8590c", lw=3)
    label = ax.text(0.03, 0.99, "", transform=ax.transAxes, va="top", fontsize=8, family="monospace")

    def draw(k: int):
        e = np.array([np.cos(theta[k]), np.sin(theta[k])])
        tip, tail = np.array([x[k], y[k]]) + nose * e, np.array([x[k], y[k]]) - base * e
        jet = -np.array([np.cos(theta[k] - gimbal[k]), np.sin(theta[k] - gimbal[k])])  # exhaust opposes thrust
        end = tail + 0.8 * v["length_m"] * thrust[k] * jet
        flown.set_data(x[: k + 1], y[: k + 1])
        body.set_data([tail[0], tip[0]], [tail[1], tip[1]])
        flame.set_data([tail[0], end[0]], [tail[1], end[1]])
        label.set_text(f"t = {d['t'][k]:5.2f} s\nthrottle {100 * thrust[k]:3.0f} %\npitch {np.degrees(theta[k]):5.1f}°")
        return flown, body, flame, label

    animation = FuncAnimation(fig, draw, frames=len(x), blit=True)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    video = out.suffix == ".mp4"
    if video and not FFMpegWriter.isAvailable():
        raise InputError(f"`out`: {out.name} needs ffmpeg, which is not installed; write a .gif instead")
    animation.save(out, writer=FFMpegWriter(fps=fps) if video else PillowWriter(fps=fps), dpi=80)
    plt.close(fig)
    return out


def plot_compare(runs: dict[str, dict], path: Path) -> list[Path]:
    return save(figure_compare(runs), path, ("png",))
