"""Property-based tests: any case file or argument gives a verified solve or a one-line error."""

import json
import tomllib

import tomli_w
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from flipnlp import InputError, build_problem
from flipnlp.case import parse_case

from helpers import CASE1, case1_table, run_cli, write_case

TABLE = case1_table()
KEYS = [(section, key) for section, body in TABLE.items() if isinstance(body, dict) for key in body]
VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**6), 10**6),
    st.text(max_size=6),
    st.booleans(),
    st.lists(st.floats(allow_nan=True), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)
MUTATIONS = st.one_of(
    st.tuples(st.just("set"), st.sampled_from(KEYS), VALUES),
    st.tuples(st.just("delete"), st.sampled_from(KEYS), st.none()),
    st.tuples(st.just("add"), st.sampled_from(KEYS), VALUES),
    st.tuples(st.just("drop-section"), st.sampled_from(sorted(TABLE)), st.none()),
)


def mutate(table, mutation):
    kind, where, value = mutation
    if kind == "drop-section":
        del table[where]
    elif kind == "set":
        table[where[0]][where[1]] = value
    elif kind == "delete":
        del table[where[0]][where[1]]
    else:
        table[where[0]][where[1] + "_extra"] = value
    return table


def _representable(table: dict) -> bool:
    try:
        tomllib.loads(tomli_w.dumps(table))
    except (TypeError, ValueError):
        return False
    return True


def _cheap(flag: str, value: str) -> bool:
    """A size flag drawn as, say, ``999999`` would run for hours: keep K and the iterations small."""
    try:
        number = float(value)  # what int() and float() accept, Unicode digits and spaces included
    except ValueError:
        return True
    return flag not in ("--nodes", "--adam-iterations") or number <= 200


@settings(max_examples=400, deadline=None)
@given(st.lists(MUTATIONS, min_size=1, max_size=3))
@example([("set", ("scaling", "length_m"), 1.3407807929942597e154)])  # found by hypothesis: L**3 overflowed
def test_any_mutated_case_parses_or_names_its_field(mutations):
    table = case1_table()
    for m in mutations:
        if (m[0] == "drop-section" and m[1] not in table) or (m[0] != "drop-section" and m[1][0] not in table):
            continue
        if m[0] == "delete" and m[1][1] not in table[m[1][0]]:
            continue
        mutate(table, m)
    try:
        case = parse_case(table)
    except InputError as exc:
        message = str(exc)
        assert "\n" not in message and ":" in message
        return
    build_problem(case)  # a case that validates must also build


@settings(max_examples=200, deadline=None)
@given(st.integers(min_value=0, max_value=len(CASE1.read_text())))
def test_truncated_case_files_are_refused_or_complete(tmp_path_factory, cut):
    path = tmp_path_factory.mktemp("cut") / "case.toml"
    path.write_text(CASE1.read_text()[:cut])
    from flipnlp import load_case

    try:
        load_case(path)
    except InputError as exc:
        assert "\n" not in str(exc)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(MUTATIONS)
def test_cli_on_mutated_case_files(tmp_path, mutation):
    table = mutate(case1_table(), mutation)
    assume(_representable(table))  # e.g. NaN inside a nested list is fine, None is not
    out = tmp_path / f"run-{abs(hash(str(mutation)))}"
    case = str(write_case(tmp_path, table))
    result = run_cli("solve", "--no-adam", "--no-plots", "--no-compile", "--case", case, "--out", str(out))
    assert "Traceback" not in result.stderr
    assert result.returncode in (0, 1, 2)
    if result.returncode == 2:
        assert len(result.stderr.strip().splitlines()) == 1 and not out.exists()
    else:
        data = json.loads((out / "solution_ipopt.json").read_text())
        assert data["success"] is (result.returncode == 0)
        assert not data["success"] or data["verification"]["passed"]


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.sampled_from(["--cd", "--nodes", "--adam-iterations", "--lr-max"]),
    st.text(st.characters(exclude_characters="\x00", exclude_categories=("Cs",)), min_size=1, max_size=6),
)
def test_cli_arguments_never_trace_back(tmp_path, flag, value):
    assume(_cheap(flag, value))
    out = tmp_path / "run"
    result = run_cli("solve", "--adam-iterations", "1", "--no-plots", "--no-compile", flag, value, "--out", str(out))
    assert "Traceback" not in result.stderr
    assert result.returncode in (0, 1, 2)
    if result.returncode == 2:
        assert len(result.stderr.strip().splitlines()) == 1
