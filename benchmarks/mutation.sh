#!/usr/bin/env bash
# Mutation testing of the verdict code (docs/testing.md): every mutant of the functions that decide success
# and count results, run against the fast tests that judge them ([tool.mutmut] in pyproject.toml).
#   bash benchmarks/mutation.sh            # from the repository's root, in its venv; ~10-20 min on 2 cores
# Prints mutmut's results: "killed" is a test that failed on the mutant; every "survived" must be killed by a
# new test or explained as equivalent in docs/testing.md.
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install -q "mutmut==3.8.1"
rm -rf mutants
FUNCTIONS=(
    "flipnlp.verify.*"
    "flipnlp.flip.*"
    "flipnlp.sensitivity.x_shifted*"
    "flipnlp.closedloop.x_touchdown*"
    "flipnlp.closedloop.x_summarize*"
    "flipnlp.closedloop.x__percentiles*"
)
mutmut run --max-children "$(nproc)" "${FUNCTIONS[@]}"
mutmut results --all true | grep -E "$(printf '%s|' "${FUNCTIONS[@]}" | sed 's/\./\\./g; s/\*/.*/g; s/|$//')" \
    | sort | uniq -c | sort -rn | head -5 || true
mutmut results
