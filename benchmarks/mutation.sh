#!/usr/bin/env bash
# Mutation testing of the verdict code (docs/testing.md): every mutant of the functions that decide success and
# count results, run against the fast in-process tests that judge them ([tool.mutmut] in pyproject.toml).
#   bash benchmarks/mutation.sh        # from anywhere, in the project's venv; about 3 min on 2 cores
# Prints the count of each outcome and every mutant that was not killed: each "survived" must be killed by a new
# test or be explained as equivalent in docs/testing.md. Not part of CI (it runs the tests some 900 times).
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install -q "mutmut==3.8.1"
rm -rf mutants && mkdir mutants
FUNCTIONS=(
    "flipnlp.verification.*"
    "flipnlp.transcription.flip_window.*"
    "flipnlp.solvers.sensitivity.x_shifted*"
    "flipnlp.studies.closed_loop.study.x_touchdown*"
    "flipnlp.studies.closed_loop.study.x_summarize*"
    "flipnlp.studies.closed_loop.study.x__percentiles*"
)
mutmut run --max-children "$(nproc)" "${FUNCTIONS[@]}" > mutants/run.log 2>&1 || { tail -30 mutants/run.log; exit 1; }
mutmut results --all true > mutants/results.txt
echo "outcome of each mutant:"
grep -E "flipnlp\.(verification|transcription\.flip_window|solvers\.sensitivity\.x_shifted|studies\.closed_loop\.study\.x_(touchdown|summarize|_percentiles))" \
    mutants/results.txt | awk -F': ' '{print $2}' | sort | uniq -c
echo "not killed:"
grep -E "flipnlp\.(verification|transcription\.flip_window|solvers\.sensitivity\.x_shifted|studies\.closed_loop\.study\.x_(touchdown|summarize|_percentiles))" \
    mutants/results.txt | grep -v ": killed" || echo "    none"
