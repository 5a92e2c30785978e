"""Side-by-side summary of solutions: a rich table for people, a dict for files."""

from __future__ import annotations

import math

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from flipnlp.sections import ConstantDragAero
from flipnlp.solution import Solution

ROWS = (
    ("status", "status", lambda s: s.status),
    ("verified landing", "success", lambda s: s.success),
    ("objective [-]", "objective", lambda s: s.objective),
    ("fuel [kg]", "fuel_kg", lambda s: s.verification.fuel_kg),
    ("final time [s]", "final_time_s", lambda s: s.final_time_s),
    ("position error [m]", "position_error_m", lambda s: s.verification.position_error_m),
    ("velocity error [m/s]", "velocity_error_mps", lambda s: s.verification.velocity_error_mps),
    ("pitch error [deg]", "pitch_error_deg", lambda s: s.verification.pitch_error_deg),
    ("pitch-rate error [deg/s]", "pitch_rate_error_degps", lambda s: s.verification.pitch_rate_error_degps),
    ("max bound violation [-]", "max_bound_violation", lambda s: s.verification.max_bound_violation),
    ("path below pad [m]", "below_pad_m", lambda s: s.verification.below_pad_m),
    ("flip time [s]", "flip_time_s", lambda s: s.verification.flip_time_s),
    ("iterations", "iterations", lambda s: s.iterations),
    ("evaluation", "evaluation", lambda s: evaluation(s.build)),
    ("build + compile [s]", "build_time_s", lambda s: s.build.get("build_time_s", math.nan)),
    ("solve time [s]", "solve_time_s", lambda s: s.solve_time_s),
)


def evaluation(build: dict) -> str:
    """How a solution's solver was evaluated, e.g. ``compiled C (cache hit)`` or ``CasADi VM``."""
    if not build:
        return "—"
    cache = build.get("cache", "off")
    return build["evaluation"] + (f" (cache {cache})" if cache != "off" else "")


def _fmt(value) -> str:
    if isinstance(value, bool):
        return "[green]yes[/]" if value else "[red]no[/]"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return "—"
        return f"{value:.6g}" if abs(value) >= 1 else f"{value:.4g}"
    return escape(str(value))


def summary_rows(solutions: dict[str, Solution], extra: dict[str, dict] | None = None) -> dict:
    """``{label: {key: value}}`` with the numbers of the table (for ``report.json``)."""
    out = {label: {key: get(sol) for _, key, get in ROWS} for label, sol in solutions.items()}
    for label, values in (extra or {}).items():
        out[label].update(values)
    return out


def summary_table(solutions: dict[str, Solution], title: str, extra_rows: dict[str, dict] | None = None) -> Table:
    """One column per solution, one row per metric; ``extra_rows`` adds rows by name."""
    table = Table(title=title, title_justify="left")
    table.add_column("")
    for label in solutions:
        table.add_column(label, justify="right")
    for name, _, get in ROWS:
        table.add_row(escape(name), *(_fmt(get(s)) for s in solutions.values()))
    for name, values in (extra_rows or {}).items():
        table.add_row(escape(name), *(_fmt(values.get(label, float("nan"))) for label in solutions))
    return table


def run_title(case, nodes: int, transcription: str, free_time: bool) -> str:
    """The main job's table title: case, C_D (or the surrogate), intervals, transcription, t_f."""
    drag = f"C_D {case.aero.drag_coefficient:g}, " if isinstance(case.aero, ConstantDragAero) else "surrogate aero, "
    horizon = "t_f free" if free_time else f"t_f {case.time.final_time_s:g} s"
    if case.phase:
        horizon = " + ".join(f"{ph.name} ({ph.intervals})" for ph in case.phase) + " phases, durations free"
    return f"{case.name}: {drag}{nodes} intervals, {transcription}, {horizon}"


def phase_table(solution: Solution, label: str) -> Table:
    """The phases of ``solution`` (a phased case's): when each starts and ends, and the height and fuel there."""
    table = Table(title=f"phases of the {label} optimum", title_justify="left")
    for col in ("phase", "intervals", "start [s]", "duration [s]", "height at its end [m]", "fuel by its end [kg]"):
        table.add_column(escape(col), justify="left" if col == "phase" else "right")
    mass = solution.states[6]
    for ph in solution.phases:
        last = ph["last_node"]
        table.add_row(ph["name"], str(last - ph["first_node"]), f"{ph['start_s']:.2f}", f"{ph['duration_s']:.2f}",
                      f"{solution.states[1, last]:.1f}", f"{mass[0] - mass[last]:.1f}")  # fmt: skip
    return table


def comparison_rows(check) -> dict:
    """Control differences to the reference optimum, for every other column (the reference shows —)."""
    others = {k: v for k, v in check.comparison.items() if k != check.reference_label}
    return {
        f"throttle MAE vs {check.reference_label} [% range]": {k: v["throttle_mae_pct"] for k, v in others.items()},
        f"gimbal MAE vs {check.reference_label} [% range]": {k: v["gimbal_mae_pct"] for k, v in others.items()},
    }


def sensitivity_table(sensitivities: dict, label: str) -> Table:
    """The optimum's sensitivities, one row per parameter: kg of fuel and objective per stated unit."""
    table = Table(title=f"sensitivities of the {label} optimum (KKT, linear)", title_justify="left")
    for col in ("parameter", "per", "fuel [kg]", "objective [-]"):
        table.add_column(escape(col), justify="right" if "[" in col else "left")
    for name, s in sensitivities.items():
        table.add_row(name, escape(s["per"]), f"{s['d_fuel_kg']:+.4g}", f"{s['d_objective']:+.4g}")
    return table


def refinement_table(passes) -> Table:
    """One row per refinement pass (:class:`~flipnlp.solvers.refine.RefinementPass`): the grid, its largest
    local error, the intervals it split, Ipopt's iterations and time, the verdict."""
    table = Table(title=escape("mesh refinement (local error in units of [tolerance])"), title_justify="left")
    for col in ("pass", "intervals", "largest local error", "split", "iterations", "time [s]", "verdict"):
        table.add_column(escape(col), justify="right" if col != "verdict" else "left")
    for i, p in enumerate(passes):
        verdict = "verified" if p.verified else "; ".join(p.failures) or p.status
        table.add_row(str(i), str(p.nodes), f"{p.largest_error:.3g}", str(p.split), str(p.iterations),
                      f"{p.time_s:.2f}", escape(verdict))  # fmt: skip
    return table


def print_table(table: Table) -> None:
    """Print to the terminal, or when the output is a file or pipe as wide as the table needs
    (at least 120 columns): a log keeps every digit."""
    console = Console()
    if not console.is_terminal:
        console = Console(width=max(120, Console(width=10_000).measure(table).maximum))
    console.print(table)


def _short(value: float) -> str:
    """Two significant digits, whole numbers from 100 up (a table cell)."""
    return f"{value:.0f}" if abs(value) >= 100 else f"{value:.2g}"


def sweep_table(summary: dict, samples: int, seed: int) -> Table:
    """The sweep's verified counts, fuel percentiles, iterations and times per C_D and method."""
    table = Table(title=f"sweep: {samples} samples, seed {seed}", title_justify="left")
    confidence = next(iter(next(iter(summary.values())).values()))["confidence"] if summary else 0.95
    for col in (
        "C_D",
        "method",
        "verified",
        f"rate [%] ({100 * confidence:g} % CI)",
        "fuel p50 (p5–p95) [kg]",
        "median iterations",
        "median time [s]",
    ):
        table.add_column(escape(col), justify="right")
    for cd, per in summary.items():
        for method, s in per.items():
            p = s["fuel_kg_p5_p50_p95"]
            fuel = f"{p[1]:.0f} ({p[0]:.0f}–{p[2]:.0f})" if p else "—"
            table.add_row(
                cd,
                method,
                f"{s['verified']}/{s['samples']}",
                _rate(s["success_rate_pct"] / 100, s["success_rate_ci"]),
                fuel,
                f"{s['median_iterations']:.0f}",
                f"{s['median_time_s']:.2f}",
            )
    return table


def pareto_tables(flips: list[dict], times: list[dict], optimum: dict, case) -> list[Table]:
    """Fuel against the flip limit, and against t_f with the free-time optimum (every point verified or not)."""
    tables = []
    table = Table(title=f"fuel against the flip limit ({case.name}, t_f {case.time.final_time_s:g} s)",
                  title_justify="left")  # fmt: skip
    columns = ("flip limit [s]", "status", "verified", "intervals", "flip time [s]", "fuel [kg]", "solve [s]",
               "flip phase: flip [s]", "fuel [kg]")  # fmt: skip
    for col in columns:
        table.add_column(escape(col), justify="right")
    for p in flips:
        limit = "none" if p["limit_s"] is None else f"{p['limit_s']:g}"
        flip = f"{p['flip_time_s']:.2f}" if p["verified"] else "—"
        phase = p.get("phase", {})
        phased = (f"{phase['flip_time_s']:.2f}", f"{phase['fuel_kg']:.1f}") if phase.get("verified") else ("—", "—")
        table.add_row(limit, p["status"], "yes" if p["verified"] else "no", _intervals(p), flip,
                      f"{p['fuel_kg']:.1f}" if p["verified"] else "—", f"{p['solve_time_s']:.1f}", *phased)  # fmt: skip
    tables.append(table)
    table = Table(title="fuel against the final time (flip free)", title_justify="left")
    for col in ("t_f [s]", "status", "verified", "intervals", "fuel [kg]"):
        table.add_column(escape(col), justify="right")
    for p in [*times, optimum]:
        label = f"{p['final_time_s']:.2f}" + (" (free-time optimum)" if p is optimum else "")
        table.add_row(label, p["status"], "yes" if p["verified"] else "no", _intervals(p),
                      f"{p['fuel_kg']:.1f}" if p["verified"] else "—")  # fmt: skip
    tables.append(table)
    return tables


def _intervals(point: dict) -> str:
    """A Pareto point's K, and how many refinement passes it took (``116 (1 pass)``)."""
    passes = point["refinement_passes"]
    return f"{point['nodes']}" + (f" ({passes} pass{'es' * (passes != 1)})" if passes else "")


def _rate(rate: float, interval) -> str:
    """A rate and its confidence interval in per cent: ``98.5 (95.7–99.7)``."""
    lo, hi = interval
    return f"{100 * rate:.1f} ({100 * lo:.1f}–{100 * hi:.1f})"


def closed_loop_table(summary: dict, case, runs: int, seed: int, tuning: bool = False, realism: str = "") -> Table:
    """Per method flown: landings (of the landable draws), touchdown miss and speed, fuel, re-solve times;
    ``realism`` says in the title what the truth and navigation had (``ablations.realism_text``)."""
    g = case.guidance
    latency = f"latency {g.latency_intervals} interval{'s' * (g.latency_intervals != 1)}"
    title = (
        f"closed loop: {runs} runs, {'TUNING seed' if tuning else 'held-out seed'} {seed}, "
        f"re-plan every {g.replan_every_s:g} s, {latency}{'' if g.predict else ' unpredicted'}, "
        f"{realism + ', ' if realism else ''}"
        f"envelope {case.touchdown.position_m:g} m / {case.touchdown.velocity_mps:g} m/s"
    )
    table = Table(title=title, title_justify="left")
    confidence = next(iter(summary.values()))["confidence"] if summary else 0.95
    columns = ("method", "landed", f"rate [%] ({100 * confidence:g} % CI)", "of landable [%]", "miss p50/p95 [m]",
               "speed p50/p95 [m/s]", "fuel p50 [kg]", "re-solve p50/p95 [s]", "charged p95 [s]",
               "failed/late re-solves")  # fmt: skip
    for col in columns:
        table.add_column(escape(col), justify="right", no_wrap=col == "method")
    for method, s in summary.items():
        pos, vel, fuel = s["position_m"], s["velocity_mps"], s["fuel_kg"]["p50"]
        times, charged = s.get("resolve_time_s"), s.get("resolve_charged_s")
        table.add_row(
            method,
            f"{s['landed']}/{s['runs']}" + (f" ({len(s['in_air'])} in air)" if s.get("in_air") else ""),
            _rate(s["landing_rate"], s["landing_rate_ci"]),
            "—"
            if not s["landable"]
            else f"{s['landed_landable']}/{s['landable']}: "
            + _rate(s["landed_landable"] / s["landable"], s["landable_rate_ci"]),
            "—" if pos["p50"] is None else f"{_short(pos['p50'])}/{_short(pos['p95'])}",
            "—" if vel["p50"] is None else f"{_short(vel['p50'])}/{_short(vel['p95'])}",
            "—" if fuel is None else f"{fuel:.0f}",
            "—" if not times or times["p50"] is None else "{p50:.3f}/{p95:.3f}".format(**times),
            "—" if not charged or charged["p95"] is None else f"{charged['p95']:.3f}",
            "—" if times is None else f"{s['failed_resolves']}/{s['late_resolves']}",
        )
    return table


def plan_line(plan, unit: str = "runs") -> str:
    """A sequential study's plan in one line, printed before its first run."""
    return f"sequential study: looks after {', '.join(map(str, plan.looks))} {unit}, each at {100 * plan.level:.3g} %"


def sequential_line(record: dict, rate: str = "landing rate", success: str = "landed") -> str:
    """A sequential study's verdict in one line, with the numbers it rests on (``rate``: what is certified,
    ``success``: what one success is called)."""
    claim = f"{record['method']} {rate} >= {100 * record['target_rate']:g} %"
    return (
        f"claim '{claim}' at {100 * record['confidence']:g} % confidence: {record['verdict'].upper()} after "
        f"{record['runs_used']} runs ({record['successes']} {success}; looks at {record['looks']}, each at "
        f"{100 * record['level_per_look']:.3g} %)"
    )


def compare_table(runs: dict[str, dict]) -> Table:
    """Several runs' Ipopt optima side by side (their solution files), the fuel against the first."""
    first = next(iter(runs.values()))["verification"]["fuel_kg"]
    rows = {
        "case": lambda d: d["case"]["name"],
        "C_D": lambda d: d["case"]["aero"].get("drag_coefficient", "surrogate"),
        "method": lambda d: d["method"],
        "intervals K": lambda d: len(d["thrust"]),
        "verified": lambda d: "yes" if d["success"] else "NO",
        "fuel [kg]": lambda d: f"{d['verification']['fuel_kg']:.1f}",
        "fuel vs first [%]": lambda d: f"{100 * (d['verification']['fuel_kg'] / first - 1):+.3f}",
        "final time [s]": lambda d: f"{d['final_time_s']:.3f}",
        "flip time [s]": lambda d: f"{d['verification']['flip_time_s'] or float('nan'):.3f}",
        "iterations": lambda d: d["iterations"],
        "solve time [s]": lambda d: f"{d['solve_time_s']:.3f}",
    }
    table = Table(title=f"{len(runs)} runs, Ipopt optima", title_justify="left")
    table.add_column("")
    for name in runs:
        table.add_column(escape(name), justify="right")
    for label, get in rows.items():
        table.add_row(escape(label), *(escape(str(get(d))) for d in runs.values()))
    return table


def training_table(report, widths: list[int], activation: str, seed: int, heldout: bool) -> Table:
    """A trained surrogate's train (and held-out) errors per coefficient."""
    table = Table(title=f"surrogate {widths} {activation}, seed {seed}", title_justify="left")
    for col in ("", "CL", "CD", "CM"):
        table.add_column(col, justify="right")
    table.add_row("train max |error|", *(f"{v:.3g}" for v in report.train_max_abs))
    if heldout:
        table.add_row("held-out max |error|", *(f"{v:.3g}" for v in report.heldout_max_abs))
        table.add_row("held-out max |error| [% range]", *(f"{v:.2f}" for v in report.heldout_max_abs_pct_range))
    return table
