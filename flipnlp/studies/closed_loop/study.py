"""``flipnlp closed-loop``: disturbed runs flown four ways, every touchdown measured in the truth.

Each run draws its disturbances (:mod:`flipnlp.studies.closed_loop.truth`) and flies them with each
of its methods (all four, or the subset ``RunSpec.methods`` names; the draws do
not depend on it):

- ``open_loop``: the nominal optimum's controls played back;
- ``lqr``: the nominal optimum tracked by time-varying LQR (:mod:`flipnlp.studies.closed_loop.lqr`), no re-planning;
- ``closed_loop_naive``: re-planning from the measured state, no estimation, no reserve;
- ``closed_loop``: re-planning with the case's ``[guidance]`` aids (estimation, reserve).

One row per run and method goes to ``rows.jsonl`` (resumable, as ``sweep``);
:func:`summarize` gives ``summary.json``. With ``save_runs`` every run is
written as ``runs/NNNN.json``: the truth case, the draw (gusts included) and,
per method, the segments the engine flew and the truth states, enough to
re-fly it (:func:`flipnlp.studies.closed_loop.truth.refly`).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flipnlp.case import Case
from flipnlp.errors import InputError
from flipnlp.methods import GuidanceMethod
from flipnlp.solvers.codegen import IN_VM, Evaluation
from flipnlp.studies.batch import LOCAL_POOL, Batch
from flipnlp.studies.closed_loop.nominal import lqr_tracking, nominal_plan
from flipnlp.studies.confidence import check_confidence, clopper_pearson
from flipnlp.studies.ellipses import dispersion_ellipse

METHODS = tuple(GuidanceMethod)  # open_loop, lqr, closed_loop_naive, closed_loop: the table's order
REPLANNING = tuple(m for m in GuidanceMethod if m.replans)  # the methods that re-solve the NLP in flight
MANIFEST = "closed_loop.json"
TUNING_SEEDS = (range(1001), (424242,))
"""Seeds the guidance's settings were chosen on (0-999; 1000, whose misses chose the upright stretch; 424242,
the latency measurement's): a study drawn from them is a tuning study, reported only with that label."""
DEFAULT_SEED = 2000  # held out


def is_tuning_seed(seed: int) -> bool:
    """Whether ``seed`` is one of :data:`TUNING_SEEDS`."""
    return any(seed in seeds for seeds in TUNING_SEEDS)


RUN_FORMAT = "flipnlp-closed-loop-run"


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run: the (effective) case, its draw and how to evaluate the solver."""

    index: int
    case: Case
    draw: object  # flipnlp.studies.closed_loop.truth.Draw
    evaluation: Evaluation = IN_VM
    save_dir: str | None = None
    methods: tuple[str, ...] = METHODS

    @property
    def id(self) -> str:
        return f"{self.index:04d}"


def draw_runs(
    case: Case,
    runs: int,
    seed: int,
    *,
    evaluation: Evaluation = IN_VM,
    save_dir: Path | None = None,
    methods: tuple[str, ...] = METHODS,
) -> list[RunSpec]:
    """``runs`` seeded draws from ``case.disturbance``, to be flown by ``methods`` (the draws do not depend on them).

    Raises
    ------
    InputError
        ``runs < 1``, or no or an unknown method (each named as its parameter).
    """
    from flipnlp.studies.closed_loop.truth import draw_disturbances

    if runs < 1:
        raise InputError(f"`runs`: must be >= 1, got {runs}")
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise InputError(f"`methods`: expected some of {', '.join(METHODS)}, got {','.join(methods) or 'none'}")
    methods = tuple(m for m in METHODS if m in methods)
    rng = np.random.default_rng(seed)
    save = None if save_dir is None else str(save_dir)
    return [RunSpec(i, case, draw_disturbances(case, rng), evaluation, save, methods) for i in range(runs)]


def batch_identity(specs: list[RunSpec]) -> str:
    """A hash of what the runs are (effective case, draws, methods), not of how they are evaluated."""
    from flipnlp.io.export import case_toml

    texts = {case_toml(s.case) for s in specs}
    described = [sorted(texts), [[s.id, dataclasses.asdict(s.draw), list(s.methods)] for s in specs]]
    return hashlib.sha256(json.dumps(described, sort_keys=True).encode()).hexdigest()


def fly_methods(spec: RunSpec, record_plans: bool = False) -> dict:
    """The flights of one run by ``spec.methods``, and its truth (key ``truth``)."""
    from flipnlp.studies.closed_loop.flight import fly_open_loop
    from flipnlp.studies.closed_loop.guidance import fly_closed_loop
    from flipnlp.studies.closed_loop.lqr import fly_lqr
    from flipnlp.studies.closed_loop.truth import Truth

    plan, planner = nominal_plan(spec.case, spec.evaluation)
    truth = Truth(spec.case, spec.draw)
    g, replan = spec.case.guidance, functools.partial(fly_closed_loop, truth, planner, plan, record_plans=record_plans)
    full = dict(estimate=g.estimate, reserve=g.thrust_reserve, tracking=g.tracking, trim=g.gimbal_trim_prior_deg > 0)
    flights = {
        "open_loop": lambda: fly_open_loop(truth, plan, plan.duration_s),
        "lqr": lambda: fly_lqr(truth, planner.problem, *lqr_tracking(spec.case, spec.evaluation)),
        "closed_loop_naive": lambda: replan(estimate=False, reserve=0.0, method="closed_loop_naive"),
        "closed_loop": lambda: replan(**full),
    }
    return {"truth": truth, **{method: flights[method]() for method in spec.methods}}


TOUCHDOWN_COMPONENTS = ("touchdown_x_m", "touchdown_y_m", "touchdown_vx_mps", "touchdown_vy_mps")
"""The signed touchdown errors in each row (end minus target, SI), from which the ellipses are drawn."""


def touchdown(truth, flight, case: Case) -> dict:
    """Touchdown errors at the flight's end [SI, deg], fuel, depth below the pad, and the verdict.

    The flight ends at ground contact (the path reaching the pad's height), or at its last plan's end (or its
    terminal descent's, ``guidance.descent_hold_s``) when it never reached the pad: its height above the pad
    is then part of the position error. With a terminal descent (``descent_hold_s`` > 0, which sinks on until
    contact or until the propellant is gone) only a flight that reached the ground can land. Without one (an
    ablation) a flight is judged where its last plan ends.
    """
    from flipnlp.verification import terminal_errors

    states = np.array(flight.states).T
    end, target = states[:, -1], truth.problem.target * truth.problem.scales.state_si[:6]
    errors = {k.replace("_error", ""): v for k, v in terminal_errors(end, target).items()}
    env = case.touchdown
    pad = case.target.position_m[1] - case.path.max_below_target_m
    below = float(max(0.0, np.max(pad - states[1]))) if np.all(np.isfinite(states)) else math.inf
    dry = case.vehicle.mass_dry_kg
    on_ground = flight.contact_s is not None or case.guidance.descent_hold_s == 0
    landed = (
        on_ground
        and errors["position_m"] <= env.position_m
        and errors["velocity_mps"] <= env.velocity_mps
        and errors["pitch_deg"] <= env.pitch_deg
        and errors["pitch_rate_degps"] <= env.pitch_rate_degps
        and below <= env.position_m
        and float(np.min(states[6])) >= dry
    )
    signed = end[[0, 1, 3, 4]] - target[[0, 1, 3, 4]]
    return {
        **errors,
        **dict(zip(TOUCHDOWN_COMPONENTS, signed.tolist(), strict=True)),
        "landed": bool(landed),
        "contact": flight.contact_s is not None,
        "fuel_kg": float(states[6, 0] - end[6]),
        "final_mass_kg": float(end[6]),
        "below_pad_m": below,
        "landing_time_s": float(flight.segments["t_end_s"][-1]),
    }


def method_row(spec: RunSpec, flight, landing: dict) -> dict:
    """One row: the draw, the touchdown (:func:`touchdown`) and, for re-planning, the re-solves."""
    resolves = flight.resolves
    walls = [r["wall_s"] for r in resolves]
    row = {"id": f"{spec.id}/{flight.method}", "run": spec.index, "method": flight.method}
    row.update(spec.draw.scalars())
    row.update(landing)
    row.update(
        replans=len(resolves),
        failed_replans=sum(not r["accepted"] for r in resolves),
        late_replans=sum(r["late"] for r in resolves),
        reserve_released=any(r["released"] for r in resolves),
        retimed_at_s=next((r["t_s"] for r in resolves if r["retimed"]), None),
        alternative_plans=sum(r["alternative"] for r in resolves),
        resolve_p50_s=float(np.median(walls)) if walls else None,
        resolve_max_s=max(walls) if walls else None,
        resolve_times_s=walls,
        resolve_charged_s=[r["charged_s"] for r in resolves],
    )
    if flight.estimates:
        from flipnlp.studies.closed_loop.estimation import ESTIMATED

        row.update({f"estimate_{name}": value for name, value in zip(ESTIMATED, flight.estimates[-1][1:], strict=True)})
    return row


def run_document(spec: RunSpec, flights: dict, landings: dict) -> dict:
    """A saved run (SI): the truth case and draw, and per method the flown segments and truth states."""
    from flipnlp.io.export import case_toml
    from flipnlp.model.dynamics import STATE_NAMES

    truth = flights["truth"]
    methods = {}
    for method in spec.methods:
        flight = flights[method]
        states = np.array(flight.states).T.tolist()
        methods[method] = {
            "segments": flight.segments,
            "states": {"t_s": [0.0, *flight.segments["t_end_s"]], **dict(zip(STATE_NAMES, states, strict=True))},
            "resolves": flight.resolves,
            "touchdown": landings[method],
        }
    return {
        "format": RUN_FORMAT,
        "version": 2,
        "run": spec.index,
        "units": "SI; angles: pitch, gimbal in rad in states, degrees in segments; thrust_factor over thrust_max_n",
        "model": "docs/model.md, 'Closed-loop guidance': segments are flown one after another, each with its command, "
        "thrust factor and gust held, the truth case's [truth] physics and the draw's steady wind; achieved gimbal = "
        "command + draw.gimbal_misalignment_deg; the last segment ends at ground contact",
        "truth_case_toml": case_toml(truth.case),
        "draw": dataclasses.asdict(spec.draw),
        "methods": methods,
    }


def fly_run(spec: RunSpec) -> list[dict]:
    """The rows of one run (one per method, each with the run's ``landable``); never raises (errors: failed rows)."""
    from flipnlp.studies.closed_loop.oracle import landable, oracle_case

    try:
        flights = fly_methods(spec)
        plan, planner = nominal_plan(oracle_case(spec.case), spec.evaluation)  # cached; the flights' without margins
        judged = landable(flights["truth"], planner, plan)
        landings = {m: touchdown(flights["truth"], flights[m], spec.case) for m in spec.methods}
        rows = [{**method_row(spec, flights[m], landings[m]), "landable": judged} for m in spec.methods]
        if spec.save_dir is not None:
            from flipnlp.files import write_json

            write_json(Path(spec.save_dir) / f"{spec.id}.json", run_document(spec, flights, landings))
        return rows
    except Exception as exc:  # a crashed run is a failed row per method, not a failed batch
        error = f"error: {type(exc).__name__}: {exc}"
        return [{"id": f"{spec.id}/{m}", "run": spec.index, "method": m, "landed": False, "error": error}
                for m in spec.methods]  # fmt: skip


def run_batch(
    specs: list[RunSpec],
    out: Path,
    batch: Batch = LOCAL_POOL,
    study: list[RunSpec] | None = None,
) -> list[dict]:
    """Fly ``specs`` as ``batch`` says (skipping runs already complete in ``out/rows.jsonl`` with
    ``batch.resume``); its ``command`` is recorded in ``closed_loop.json``. ``specs`` may be the first
    runs of a larger ``study`` (a sequential one), whose runs identify the directory."""
    from flipnlp.studies.batch import collect, open_batch, write_rows

    out = Path(out)
    rows_path = out / "rows.jsonl"
    what = "its case, disturbances, guidance, methods, seed or number of runs"
    study = study or specs
    done = open_batch(out, MANIFEST, batch_identity(study), len(study), "closed-loop batch", what, batch)
    methods = specs[0].methods
    complete = {r["run"] for r in done if sum(d["run"] == r["run"] for d in done) == len(methods)}
    if len(done) != len(methods) * len(complete):  # a run cut short between its rows: fly it again
        done = [r for r in done if r["run"] in complete]
        write_rows(rows_path, done)
    todo = [s for s in specs if s.index not in complete]
    collect(
        fly_run,
        todo,
        rows_path,
        done,
        len(specs),
        batch,
        label="closed loop",
        metric=f"landed ({methods[-1]})",
        tally=lambda rows: float(sum(bool(r.get("landed")) for r in rows if r["method"] == methods[-1])),
    )
    order = {(s.index, m): i * len(methods) + j for i, s in enumerate(specs) for j, m in enumerate(methods)}
    return sorted((r for r in done if (r["run"], r["method"]) in order), key=lambda r: order[r["run"], r["method"]])


def _percentiles(values: list[float]) -> dict:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    if not finite:
        return {"p50": None, "p95": None, "max": None}
    return {"p50": float(np.percentile(finite, 50)), "p95": float(np.percentile(finite, 95)), "max": max(finite)}


def _ellipses(group: list[dict], probability: float = 0.9973) -> dict:
    """The 99.73 % ellipses (:mod:`flipnlp.studies.ellipses`) of the touchdown position and velocity errors."""
    mine = [r for r in group if all(k in r for k in TOUCHDOWN_COMPONENTS)]
    x, y, vx, vy = (np.array([r[k] for r in mine], float) for k in TOUCHDOWN_COMPONENTS)
    return {
        "position_m": dispersion_ellipse(np.column_stack([x, y]), probability),
        "velocity_mps": dispersion_ellipse(np.column_stack([vx, vy]), probability),
    }


def summarize(rows: list[dict], case: Case, confidence: float = 0.95) -> dict:
    """``summary.json``: per method, runs, landings with their exact ``confidence`` interval (of all draws,
    ``landing_rate_ci``, and of those the oracle judged landable, ``landable_rate_ci``), touchdown error and
    fuel percentiles, the touchdowns' 99.73 % ellipses (position and velocity), re-solve times, the runs
    that did not land (``missed_runs``, their indices: re-flown with :func:`run_study`'s ``only``) and those
    that never reached the ground (``in_air``: misses with a terminal descent, :func:`touchdown`)."""
    out = {}
    for method in METHODS:
        group = [r for r in rows if r["method"] == method]
        if not group:
            continue
        landed = sum(bool(r.get("landed")) for r in group)
        judged = [r for r in group if r.get("landable") is not None]
        landable = sum(r["landable"] for r in judged) if judged else None
        landed_landable = sum(bool(r.get("landed")) and r["landable"] for r in judged) if judged else None
        entry = {
            "runs": len(group),
            "landed": landed,
            "landing_rate": landed / len(group),
            "landing_rate_ci": clopper_pearson(landed, len(group), confidence),
            "landable": landable,
            "landed_landable": landed_landable,
            "landable_rate_ci": clopper_pearson(landed_landable, landable, confidence) if landable else None,
            "confidence": confidence,
            "touchdown_ellipses": _ellipses(group),
            **{k: _percentiles([r.get(k) for r in group]) for k in ("position_m", "velocity_mps", "pitch_deg")},
            "fuel_kg": {"p50": _percentiles([r.get("fuel_kg") for r in group])["p50"]},
            "errors": sum("error" in r for r in group),
            "missed_runs": [r["run"] for r in group if not r.get("landed")],
            "in_air": [r["run"] for r in group if r.get("contact") is False],
        }
        if method in REPLANNING:
            walls = [w for r in group for w in r.get("resolve_times_s", [])]
            charged = [c for r in group for c in r.get("resolve_charged_s", [])]
            entry.update(
                resolve_time_s=_percentiles(walls),
                resolve_charged_s=_percentiles(charged),
                failed_resolves=sum(r.get("failed_replans", 0) for r in group),
                late_resolves=sum(r.get("late_replans", 0) for r in group),
                replan_interval_s=case.guidance.replan_every_s,
            )
        out[method] = entry
    return out


@dataclass(frozen=True)
class Study:
    """A finished closed-loop study: its runs, their rows (in run and method order) and ``summary.json``'s summary."""

    specs: list
    rows: list
    summary: dict
    sequential: dict | None = None  # a sequential study's plan and verdict (:mod:`.sequential`)


def run_study(
    case: Case,
    runs: int,
    seed: int,
    out: Path,
    *,
    methods: tuple[str, ...] = METHODS,
    evaluation: Evaluation = IN_VM,
    save_runs: bool = False,
    batch: Batch = LOCAL_POOL,
    confidence: float = 0.95,
    only: tuple[int, ...] = (),
) -> Study:
    """Draw ``runs`` from ``seed``, check the nominal optimum verifies, fly them (or of them only the run
    indices ``only``: a study's misses re-flown) into ``out`` and write ``out/summary.json`` (with ``tuning``:
    whether ``seed`` is a tuning seed; rates with their exact ``confidence`` intervals). ``batch`` says how
    (:class:`~flipnlp.studies.batch.Batch`).

    Raises
    ------
    InputError
        A bad number of runs, method (:func:`draw_runs`), confidence or run index in ``only``.
    RuntimeError
        The planner's nominal optimum does not verify: nothing is flown.
    """
    check_confidence(confidence)
    check_run_indices(only, runs)
    specs = draw_checked_runs(case, runs, seed, out, methods=methods, evaluation=evaluation, save_runs=save_runs)
    specs = [s for s in specs if s.index in only] if only else specs
    rows = run_batch(specs, out, batch)
    return write_study(out, seed, specs, rows, summarize(rows, case, confidence))


def check_run_indices(indices, runs: int, name: str = "`only`") -> None:
    """Raise :class:`InputError` (naming ``name``) unless every run index is one of ``runs`` draws."""
    outside = [i for i in indices if not 0 <= i < runs]
    if outside:
        raise InputError(f"{name}: run indices must be in 0..{runs - 1}, got {outside[0]}")


def draw_checked_runs(
    case: Case, runs: int, seed: int, out: Path, *, methods: tuple, evaluation: Evaluation, save_runs: bool
) -> list[RunSpec]:
    """:func:`draw_runs` (saved under ``out/runs`` with ``save_runs``), after the planner's nominal optimum has
    verified (:func:`nominal_plan` raises otherwise, before anything is flown)."""
    save = Path(out) / "runs" if save_runs else None
    specs = draw_runs(case, runs, seed, save_dir=save, methods=methods, evaluation=evaluation)
    nominal_plan(case, evaluation)
    return specs


def write_study(out: Path, seed: int, specs: list, rows: list, summary: dict, sequential: dict | None = None) -> Study:
    """Write ``out/summary.json`` (the seed, whether it is a tuning seed, the runs flown, the summary and a
    sequential study's record) and return the :class:`Study`."""
    from flipnlp.files import write_json

    data = {"seed": seed, "tuning": is_tuning_seed(seed), "runs": len(specs), "summary": summary}
    write_json(Path(out) / "summary.json", data | ({"sequential": sequential} if sequential else {}))
    return Study(specs, rows, summary, sequential)
