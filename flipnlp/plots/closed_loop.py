"""Closed-loop figures: touchdown errors and landing rates per method, one run's plans over its flight."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from flipnlp.case import Case
from flipnlp.methods import GuidanceMethod
from flipnlp.plots.style import save
from flipnlp.studies.closed_loop.study import METHODS

STYLE = {m: {"color": m.color, "ls": m.linestyle, "label": m.legend} for m in GuidanceMethod}
DRIVERS = (
    ("thrust_bias", "thrust bias [%]", 100.0),
    ("aero_factor", "aerodynamic error [%]", 100.0),
    ("wind_mps", "steady wind [m/s] (+: towards +x)", 1.0),
)


def landing_rates(rows: list[dict], method: str, key: str, top: float, bins: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Bin centres of ``row[key]`` on ``[-top, top]`` (top > 0) and ``method``'s landing rate per bin (NaN: empty)."""
    mine = [r for r in rows if r["method"] == method and key in r]
    values = np.array([r[key] for r in mine], float)
    landed = np.array([bool(r["landed"]) for r in mine])
    edges = np.linspace(-top, top, bins + 1)
    index = np.clip(np.digitize(values, edges) - 1, 0, bins - 1)
    rates = np.array([landed[index == i].mean() if np.any(index == i) else np.nan for i in range(bins)])
    return 0.5 * (edges[1:] + edges[:-1]), rates


def figure_closed_loop(rows: list[dict], case: Case):
    """Touchdown position against speed error per method (envelope drawn), and landing rate per disturbance
    that the case varies (a spread of 0 draws no panel)."""
    drivers = [d for d in DRIVERS if getattr(case.disturbance, d[0]) > 0]
    fig, axes = plt.subplots(1, 1 + len(drivers), figsize=(4.5 * (1 + len(drivers)), 4.4), squeeze=False)
    axes = axes[0]
    ax, env = axes[0], case.touchdown
    flown = [m for m in METHODS if any(r["method"] == m for r in rows)]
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
    for ax, (key, label, factor) in zip(axes[1:], drivers, strict=True):
        for method in flown:
            centres, rates = landing_rates(rows, method, key, getattr(case.disturbance, key))
            style = STYLE[method]
            ax.plot(centres * factor, 100 * rates, marker="o", color=style["color"], ls=style["ls"],
                    gid=f"rate-{key}-{method}")  # fmt: skip
        ax.set(xlabel=label, ylabel="landing rate [%]", ylim=(-3, 103))
        ax.set_title(f"landing rate per {label.split(' [')[0]}", fontsize=9)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_closed_loop(rows: list[dict], case: Case, path: Path) -> list[Path]:
    return save(figure_closed_loop(rows, case), path, ("png",))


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
