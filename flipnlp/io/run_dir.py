"""A run directory that describes itself: ``run.json`` beside the files it lists.

``run.json`` is a manifest (:mod:`flipnlp.io.manifest`: version, commit, command,
time, platform, package versions) plus a hash of the effective case and the files
the run wrote. :func:`prepare_run_dir` refuses a directory that
holds another run (unless told to replace it, which removes that run's files
and nothing else) before any work is done; :func:`read_solution` is the one
reader of a run's solution files, with a one-line error for a missing,
truncated or foreign file.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from flipnlp.case import Case
from flipnlp.errors import InputError
from flipnlp.files import write_json
from flipnlp.io import manifest
from flipnlp.methods import Method
from flipnlp.report import summary_rows
from flipnlp.solution import read_trajectory, save_solution

MANIFEST = "run.json"
OTHER_METHODS = (Method.ADAM, Method.PTR)
"""The methods besides the reference optimum whose solutions a run writes, as ``solution_<slug>.json``."""
SOLUTION_FILES = ("solution_ipopt.json", *(f"solution_{m.slug}.json" for m in OTHER_METHODS))
FIGURE_NAMES = ("controls", "trajectory", "states", "convergence")
LEGACY_FILES = (*SOLUTION_FILES, "report.json", *(f"{n}.{e}" for n in FIGURE_NAMES for e in ("png", "svg")))


def run_files(out: Path) -> list[Path]:
    """The files of the run in ``out``: those its manifest lists, the manifest, and flipnlp's known names."""
    out = Path(out)
    names = set(LEGACY_FILES)
    listing = out / MANIFEST
    if listing.is_file():
        names.add(MANIFEST)
        try:
            names.update(str(n) for n in json.loads(listing.read_text()).get("files", []))
        except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
            pass  # a damaged manifest still marks the directory as a run
    return sorted(out / n for n in names if (out / n).is_file() and "/" not in n)


def prepare_run_dir(out: Path, case: Case, overwrite: bool = False, command: list[str] | None = None) -> Path:
    """Make ``out`` ready for a new run, or refuse it with a one-line error, before any work.

    A directory holding an earlier run of the very same ``command`` (its arguments) and case is
    replaced; one holding any other run is refused unless ``overwrite``.

    Raises
    ------
    InputError
        ``out`` is a file, or holds another run and ``overwrite`` is false.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"`out`: {out} is a file, not a directory")
    previous = run_files(out) if out.is_dir() else []
    if previous and not (overwrite or _same_run(out, case, command)):
        raise InputError(
            f"`out`: {out} holds another run ({len(previous)} files, e.g. {previous[0].name}); "
            "pass `overwrite` to replace it, or choose another directory"
        )
    for path in previous:
        path.unlink()
    out.mkdir(parents=True, exist_ok=True)
    return out


def _same_run(out: Path, case: Case, command: list[str] | None) -> bool:
    """Whether ``out/run.json`` records ``command`` (its arguments) on this effective case."""
    if command is None:
        return False
    try:
        recorded = json.loads((out / MANIFEST).read_text())
        return recorded["command"][1:] == list(command)[1:] and recorded["case_sha256"] == case_sha256(case)
    except (OSError, json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError):
        return False


def case_sha256(case: Case) -> str:
    """A hash of every effective case parameter (after overrides)."""
    return hashlib.sha256(json.dumps(case.to_dict(), sort_keys=True).encode()).hexdigest()


def write_manifest(out: Path, case: Case, files: list[Path], command: list[str] | None) -> Path:
    """Write ``out/run.json`` (:func:`flipnlp.io.manifest.write_manifest`) describing this run and listing ``files``."""
    return manifest.write_manifest(
        Path(out) / MANIFEST,
        command,
        case=case.name,
        case_sha256=case_sha256(case),
        files=sorted({Path(f).name for f in files}),
    )


def add_files(out: Path, files: list[Path]) -> None:
    """List more files (e.g. figures drawn later) in an existing manifest."""
    listing = Path(out) / MANIFEST
    if not listing.is_file():
        return
    data = json.loads(listing.read_text())
    data["files"] = sorted(set(data.get("files", [])) | {Path(f).name for f in files})
    write_json(listing, data)


def read_run_trajectory(path: Path) -> dict:
    """One solution file of a run as arrays (:func:`flipnlp.solution.read_trajectory`), its ``case`` checked.

    Raises
    ------
    InputError
        Missing, unreadable, truncated or not a flipnlp solution (one line naming the file).
    """
    trajectory = read_trajectory(path, "run")
    if not isinstance(trajectory["data"].get("case"), dict):
        raise InputError(f"run {path}: not a flipnlp solution file (missing key 'case')")
    return trajectory


def read_solution(path: Path) -> dict:
    """One solution file of a run as parsed JSON (see :func:`read_run_trajectory`)."""
    return read_run_trajectory(path)["data"]


def save_run(
    out: Path, problem, check, *, transcription: str, free_time: bool, command: list[str] | None = None
) -> list[Path]:
    """Write a cross-check's files into ``out``: ``solution_ipopt.json`` (the reference optimum),
    ``solution_adam.json`` and ``solution_ptr.json`` (when they ran), ``report.json`` and last the manifest
    ``run.json`` (recording ``command``; figures drawn later add themselves); return their paths."""
    out = Path(out)
    written = [save_solution(check.reference, problem, out / "solution_ipopt.json")]
    for method in OTHER_METHODS:
        if method in check.solutions:
            written.append(save_solution(check.solutions[method], problem, out / f"solution_{method.slug}.json"))
    report = {
        "case": problem.case.to_dict(),
        "transcription": transcription,
        "free_time": free_time,
        "reference": check.reference_label,
        "solutions": summary_rows(check.solutions, check.comparison),
    }
    if check.refined is not None:
        report["refinement"] = [p.to_dict() for p in check.refined.passes]
    written.append(write_json(out / "report.json", report))
    return [*written, write_manifest(out, problem.case, written, command)]
