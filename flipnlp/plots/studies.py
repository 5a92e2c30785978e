"""Figures of many solves: the sweep's verified rates and fuel, the Pareto fronts."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from flipnlp.methods import Method
from flipnlp.plots.style import save
from flipnlp.studies.sweep import row_methods


def figure_pareto(flips: list[dict], times: list[dict], optimum: dict, case):
    """Fuel against the flip-time limit (Table 1's 2.4 s and the engine-only bound marked), and against t_f."""
    from flipnlp.transcription.flip_window import TABLE1_FLIP_S, engine_only_flip_time_s

    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.4))
    free, limited = flips[0], flips[1:]
    ok = [p for p in limited if p["verified"]]
    left.plot([p["limit_s"] for p in ok], [p["fuel_kg"] / 1e3 for p in ok], "o-", color="#1f4e79",
              label="Ipopt optimum, node window (verified)", gid="flip-front")  # fmt: skip
    phased = [p for p in limited if p.get("phase", {}).get("verified")]
    if phased:
        label = "Ipopt optimum, flip as a phase (verified)"
        left.plot([p["limit_s"] for p in phased], [p["phase"]["fuel_kg"] / 1e3 for p in phased], "s--",
                  color="#2e7d4f", label=label, gid="flip-phase-front")  # fmt: skip
    failed = [p["limit_s"] for p in limited if not p["verified"]]
    if failed:
        bottom = min([p["fuel_kg"] for p in ok] + [free["fuel_kg"]]) / 1e3
        left.plot(failed, [bottom] * len(failed), "x", color="#c0392b", ms=9, label="infeasible / not verified",
                  gid="flip-infeasible")  # fmt: skip
    left.axhline(free["fuel_kg"] / 1e3, color="0.4", ls="--", lw=1,
                 label=f"unconstrained optimum (flips in {free['flip_time_s']:.1f} s)")  # fmt: skip
    left.axvline(TABLE1_FLIP_S, color="#e67e22", ls=":", label=f"Table 1: {TABLE1_FLIP_S:g} s")
    bound = engine_only_flip_time_s(case)
    left.axvline(bound, color="#8e44ad", ls=":", label=f"engine-only rest-to-rest bound {bound:.2f} s")
    left.set(xlabel="flip-time limit [s]", ylabel="fuel [t]")
    left.set_title("the fuel cost of a fast flip (t_f fixed)", fontsize=9)
    left.legend(fontsize=7)
    left.grid(alpha=0.3)
    good = [p for p in times if p["verified"]]
    right.plot([p["final_time_s"] for p in good], [p["fuel_kg"] / 1e3 for p in good], "o-", color="#1f4e79",
               label="fixed t_f (verified)", gid="time-front")  # fmt: skip
    unverified = [p["final_time_s"] for p in times if not p["verified"]]
    if unverified and good:
        right.plot(unverified, [min(p["fuel_kg"] for p in good) / 1e3] * len(unverified), "x", color="#c0392b",
                   ms=9, label="infeasible / not verified", gid="time-unverified")  # fmt: skip
    if optimum["verified"]:
        right.plot([optimum["final_time_s"]], [optimum["fuel_kg"] / 1e3], "*", color="#c0392b", ms=14,
                   label=f"free-time optimum {optimum['final_time_s']:.2f} s", gid="free-time")  # fmt: skip
    right.set(xlabel="final time t_f [s]", ylabel="fuel [t]")
    right.set_title("fuel against the landing time (flip free)", fontsize=9)
    right.legend(fontsize=7)
    right.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_pareto(flips: list[dict], times: list[dict], optimum: dict, case, path: Path) -> list[Path]:
    return save(figure_pareto(flips, times, optimum, case), path, ("png",))


def figure_sweep(rows: list[dict]):
    """Success map over the dispersed speed and flight-path angle per method (C_D groups coloured), and
    the fuel of the verified landings per C_D group and method, side by side."""
    methods = row_methods(rows)
    fig, axes = plt.subplots(1, len(methods) + 1, figsize=(4.5 * (len(methods) + 1), 4.4))
    groups = sorted({r["cd"] for r in rows}, key=lambda c: -1 if c is None else c)
    colors = dict(zip(groups, plt.get_cmap("viridis")(np.linspace(0.1, 0.85, len(groups))), strict=True))
    name = {cd: "all" if cd is None else f"C_D {cd:g}" for cd in groups}
    for ax, method in zip(axes[:-1], methods, strict=True):
        m = method.slug
        ok_all = np.array([bool(r.get(f"{m}_success")) for r in rows])
        for cd in groups:
            mine = [r for r in rows if r["cd"] == cd]
            speed = np.array([r["d_speed_mps"] for r in mine])
            gamma = np.array([r["d_flight_path_deg"] for r in mine])
            ok = np.array([bool(r.get(f"{m}_success")) for r in mine])
            ax.scatter(speed[ok], gamma[ok], s=16, color=colors[cd], label=f"{name[cd]}: {ok.sum()}/{ok.size}",
                       gid=f"ok-{m}-{name[cd]}")  # fmt: skip
            ax.scatter(speed[~ok], gamma[~ok], s=26, marker="x", color="#c0392b", gid=f"fail-{m}-{name[cd]}")
        ax.set_title(f"{method.legend}: {100 * ok_all.mean():.1f} % verified (x: not)", fontsize=9)
        ax.set_xlabel("initial speed offset [m/s]")
        ax.set_ylabel("flight-path angle offset [deg]")
        ax.legend(fontsize=7, title="verified", title_fontsize=7)
        ax.grid(alpha=0.3)
    ax, width = axes[-1], 0.8 / len(methods)
    for j, method in enumerate(methods):
        m = method.slug
        data = [[r[f"{m}_fuel_kg"] / 1e3 for r in rows if r["cd"] == cd and r.get(f"{m}_success")] for cd in groups]
        positions = [i + (j - (len(methods) - 1) / 2) * width for i in range(len(groups))]
        kept = [(p, d) for p, d in zip(positions, data, strict=True) if d]
        if kept:
            box = ax.boxplot([d for _, d in kept], positions=[p for p, _ in kept], widths=0.85 * width,
                             patch_artist=True, manage_ticks=False)  # fmt: skip
            for patch in box["boxes"]:
                patch.set(facecolor=method.color, alpha=0.35 if method is Method.IPOPT_WARM else 0.7)
            ax.plot([], [], color=method.color, lw=6, alpha=0.6, label=method.legend)
    ax.set_xticks(range(len(groups)), [name[cd] for cd in groups])
    ax.set_ylabel("fuel of the verified landings [t]")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return fig


def plot_sweep(rows: list[dict], path: Path) -> list[Path]:
    return save(figure_sweep(rows), path, ("png",))
