"""Side-by-side summary of solutions: a rich table for people, a dict for files."""

from __future__ import annotations

import math

from rich.console import Console
from rich.markup import escape
from rich.table import Table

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


def sensitivity_table(sensitivities: dict, label: str) -> Table:
    """The optimum's sensitivities, one row per parameter: kg of fuel and objective per stated unit."""
    table = Table(title=f"sensitivities of the {label} optimum (KKT, linear)", title_justify="left")
    for col in ("parameter", "per", "fuel [kg]", "objective [-]"):
        table.add_column(escape(col), justify="right" if "[" in col else "left")
    for name, s in sensitivities.items():
        table.add_row(name, escape(s["per"]), f"{s['d_fuel_kg']:+.4g}", f"{s['d_objective']:+.4g}")
    return table


def print_table(table: Table) -> None:
    """Print to the terminal, or when the output is a file or pipe as wide as the table needs
    (at least 120 columns): a log keeps every digit."""
    console = Console()
    if not console.is_terminal:
        console = Console(width=max(120, Console(width=10_000).measure(table).maximum))
    console.print(table)
