"""Closed-loop figures: touchdown errors and landing rates per method, one run's plans over its flight."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from flipnlp.case import Case
from flipnlp.methods import GuidanceMethod
from flipnlp.plots.style import save
from flipnlp.studies.closed_loop.sequential import certified_method
from flipnlp.studies.closed_loop.study import METHODS, TOUCHDOWN_COMPONENTS
from flipnlp.studies.confidence import clopper_pearson
from flipnlp.studies.ellipses import dispersion_ellipse, outline

STYLE = {m: {"color": m.color, "ls": m.linestyle, "label": m.legend} for m in GuidanceMethod}
DRIVERS = (
    ("thrust_bias", "thrust bias [%]", 100.0),
    ("aero_factor", "aerodynamic error [%]", 100.0),
    ("wind_mps", "steady wind [m/s] (+: towards +x)", 1.0),
)


def landing_rates(
    rows: list[dict], method: str, key: str, top: float, bins: int = 6, confidence: float = 0.95
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bin centres of ``row[key]`` on ``[-top, top]`` (top > 0), ``method``'s landing rate per bin and its exact
    ``confidence`` interval, (2, bins) (NaN: an empty bin)."""
    mine = [r for r in rows if r["method"] == method and key in r]
    values = np.array([r[key] for r in mine], float)
    landed = np.array([bool(r["landed"]) for r in mine])
    edges = np.linspace(-top, top, bins + 1)
    index = np.clip(np.digitize(values, edges) - 1, 0, bins - 1)
    counts = [(int(landed[index == i].sum()), int(np.sum(index == i))) for i in range(bins)]
    rates = np.array([k / n if n else np.nan for k, n in counts])
    intervals = np.array([clopper_pearson(k, n, confidence) if n else (np.nan, np.nan) for k, n in counts]).T
    return 0.5 * (edges[1:] + edges[:-1]), rates, intervals


def figure_closed_loop(rows: list[dict], case: Case, confidence: float = 0.95):
    """Touchdown position against speed error per method (envelope drawn); the full guidance's touchdowns
    in the position and velocity planes with their 99.73 % ellipses and the envelope's circles; and the
    landing rate per disturbance that the case varies (a spread of 0 draws no panel), each bin's exact
    ``confidence`` interval as a bar."""
    drivers = [d for d in DRIVERS if getattr(case.disturbance, d[0]) > 0]
    fig, axes = plt.subplots(1, 3 + len(drivers), figsize=(4.5 * (3 + len(drivers)), 4.4), squeeze=False)
    axes = axes[0]
    flown = [m for m in METHODS if any(r["method"] == m for r in rows)]
    _touchdown_errors(axes[0], rows, flown, case.touchdown)
    mine = [r for r in rows if r["method"] == certified_method(tuple(flown)) and TOUCHDOWN_COMPONENTS[0] in r]
    env = case.touchdown
    _touchdown_plane(axes[1], mine, TOUCHDOWN_COMPONENTS[:2], env.position_m, ("x", "height"), "m")
    _touchdown_plane(axes[2], mine, TOUCHDOWN_COMPONENTS[2:], env.velocity_mps, ("v_x", "v_y"), "m/s")
    for ax, (key, label, factor) in zip(axes[3:], drivers, strict=True):
        for method in flown:
            centres, rates, (lo, hi) = landing_rates(rows, method, key, getattr(case.disturbance, key), 6, confidence)
            style, shift = STYLE[method], 0.02 * (flown.index(method) - (len(flown) - 1) / 2)  # bars side by side
            x = (centres + shift * getattr(case.disturbance, key)) * factor
            line, _, (bars,) = ax.errorbar(x, 100 * rates, yerr=100 * np.array([rates - lo, hi - rates]), marker="o",
                                           ms=4, capsize=2, lw=1, color=style["color"], ls=style["ls"])  # fmt: skip
            line.set_gid(f"rate-{key}-{method}")
            bars.set_gid(f"interval-{key}-{method}")
        ax.set(xlabel=label, ylabel=f"landing rate [%] ({100 * confidence:g} % interval)", ylim=(-3, 103))
        ax.set_title(f"landing rate per {label.split(' [')[0]}", fontsize=9)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def _touchdown_errors(ax, rows: list[dict], flown: list[str], env) -> None:
    for method in flown:
        mine = [r for r in rows if r["method"] == method and "position_m" in r]
        pos = np.maximum([r["position_m"] for r in mine], 1e-4)
        vel = np.maximum([r["velocity_mps"] for r in mine], 1e-4)
        landed = sum(bool(r["landed"]) for r in mine)
        style = STYLE[method]
        label = f"{style['label']}: {landed}/{len(mine)}"
        ax.scatter(pos, vel, s=12, color=style["color"], alpha=0.7, label=label, gid=f"touchdown-{method}")
    ax.axvline(env.position_m, color="0.3", lw=0.9, ls=":")
    ax.axhline(env.velocity_mps, color="0.3", lw=0.9, ls=":")
    ax.text(env.position_m, env.velocity_mps, " envelope", fontsize=7, va="bottom", color="0.3")
    ax.set(xscale="log", yscale="log", xlabel="touchdown position error [m]", ylabel="touchdown speed error [m/s]")
    ax.set_title("touchdown errors (landed: inside the envelope)", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3, which="both")


def _touchdown_plane(ax, rows: list[dict], keys: tuple, radius: float, names: tuple, unit: str) -> None:
    """One method's signed touchdown errors in a plane: landed dots, missed crosses, the envelope's circle of
    ``radius`` and the 99.73 % ellipse; the frame is three envelopes wide (how many fall outside is said)."""
    points = np.array([[r[k] for k in keys] for r in rows], float).reshape(-1, 2)
    landed = np.array([bool(r["landed"]) for r in rows], bool)
    method = rows[0]["method"] if rows else "closed_loop"
    color = STYLE[method]["color"]
    ax.scatter(*points[landed].T, s=10, color=color, alpha=0.6, label="landed", gid=f"plane-{keys[0]}-landed")
    ax.scatter(*points[~landed].T, s=24, marker="x", color="#c0392b", label="missed", gid=f"plane-{keys[0]}-missed")
    t = np.linspace(0.0, 2.0 * np.pi, 200)
    ax.plot(radius * np.cos(t), radius * np.sin(t), color="0.3", lw=0.9, ls=":", label="envelope")
    ellipse = dispersion_ellipse(points)
    if ellipse is not None:
        ax.plot(*outline(ellipse), color=color, lw=1.2, gid=f"ellipse-{keys[0]}",
                label=f"99.73 % ellipse ({100 * ellipse['inside']:.1f} % inside)")  # fmt: skip
    frame = 3.0 * radius
    outside = int(np.sum(np.any(np.abs(points) > frame, axis=1)))
    ax.set(xlim=(-frame, frame), ylim=(-frame, frame), aspect="equal",
           xlabel=f"touchdown {names[0]} error [{unit}]", ylabel=f"touchdown {names[1]} error [{unit}]")  # fmt: skip
    beyond = f", {outside} beyond the frame" if outside else ""
    ax.set_title(f"{method}: {len(points)} touchdowns{beyond}", fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)


def plot_closed_loop(rows: list[dict], case: Case, path: Path, confidence: float = 0.95) -> list[Path]:
    return save(figure_closed_loop(rows, case, confidence), path, ("png",))


def _flown(flights: dict) -> list[str]:
    return [m for m in METHODS if m in flights]


def _paths(ax, flights: dict, case: Case, zoom_m: float | None = None) -> None:
    plans = flights["closed_loop"].plans if "closed_loop" in flights else []
    shades = plt.get_cmap("Blues")(np.linspace(0.25, 0.85, max(len(plans), 1)))
    tx, ty = case.target.position_m
    length = flights["truth"].problem.scales.length_m
    for plan, shade in zip(plans, shades, strict=False):
        x, y = plan.states[0] * length, plan.states[1] * length
        ax.plot(x, y - ty, color=shade, lw=0.7, alpha=0.7, gid=f"plan-{plan.start_s:.2f}")
    if plans:
        ax.plot([], [], color=shades[-1], lw=0.7, label=f"{len(plans)} successive plans (light: early)")
    for method in _flown(flights):
        states = np.array(flights[method].states).T
        style = STYLE[method]
        ax.plot(states[0], states[1] - ty, color=style["color"], ls=style["ls"], lw=1.8, label=style["label"],
                gid=f"flown-{method}")  # fmt: skip
    ax.axhline(-case.path.max_below_target_m, color="0.35", lw=1.2)
    ax.plot([tx], [0.0], marker="v", color="k", ms=8, label="pad")
    if zoom_m is not None:
        ax.set(xlim=(tx - zoom_m, tx + zoom_m), ylim=(-0.15 * zoom_m, 1.85 * zoom_m))
    ax.set(xlabel="x [m]", ylabel="height above the pad [m]")
    ax.grid(alpha=0.3)


def figure_closed_loop_run(flights: dict, case: Case, zoom_m: float = 40.0):
    """One run: flown paths and the closed loop's plans (whole, and the last ``zoom_m`` metres), throttle
    and what the estimator learned."""
    truth = flights["truth"]
    fig, axes = plt.subplots(1, 4, figsize=(20, 4.8))
    _paths(axes[0], flights, case)
    axes[0].set_title("flown paths and the closed loop's plans", fontsize=9)
    axes[0].legend(fontsize=7, loc="upper right")
    _paths(axes[1], flights, case, zoom_m)
    axes[1].set_title(f"the last {zoom_m:g} m", fontsize=9)
    ax = axes[2]
    for method in _flown(flights):
        seg = flights[method].segments
        t = np.append(seg["t_start_s"], seg["t_end_s"][-1])
        style = STYLE[method]
        ax.step(t, 100 * np.append(seg["throttle"], seg["throttle"][-1]), where="post", color=style["color"],
                ls=style["ls"], lw=1.2, gid=f"throttle-{method}")  # fmt: skip
    ax.set(xlabel="t [s]", ylabel="throttle commanded [%]")
    ax.set_title("engine commands as flown", fontsize=9)
    ax.grid(alpha=0.3)
    ax = axes[3]
    d = truth.draw
    estimates = np.array(flights["closed_loop"].estimates if "closed_loop" in flights else [])
    rows = (("thrust", 1, "#1f4e79"), ("aero", 2, "#27ae60"))
    if estimates.size:
        for name, column, color in rows:
            ax.plot(estimates[:, 0], estimates[:, column], color=color, label=f"estimated {name} factor",
                    gid=f"estimate-{name}")  # fmt: skip
        tb = 1.0 + d.thrust_bias + d.thrust_drift_per_s * estimates[:, 0]
        ax.plot(estimates[:, 0], tb, color="#1f4e79", ls=":", label="true thrust factor")
        ax.axhline(1.0 + d.aero_factor, color="#27ae60", ls=":", label="true aero factor (still air)")
        wind = ax.twinx()
        wind.plot(estimates[:, 0], estimates[:, 3], color="#8e44ad", lw=1.0, label="estimated wind x")
        wind.axhline(d.wind_mps, color="#8e44ad", ls=":", lw=1.0)
        wind.set_ylabel("wind x [m/s] (purple; dotted: the steady truth)", fontsize=8)
        ax.legend(fontsize=7, loc="lower left")
    else:
        ax.text(0.5, 0.5, "no estimator flown (closed_loop not among the methods)", ha="center", fontsize=8,
                transform=ax.transAxes)  # fmt: skip
    ax.set(xlabel="t [s]", ylabel="factor over nominal [-]")
    ax.set_title("what the guidance learned in flight", fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_closed_loop_run(flights: dict, case: Case, path: Path) -> list[Path]:
    return save(figure_closed_loop_run(flights, case), path, ("png",))
