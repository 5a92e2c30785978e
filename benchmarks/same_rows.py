"""Do two studies hold the same rows? Compare two ``rows.jsonl`` files (a sweep or a closed-loop study) on
the ids they share, leaving out the wall-clock fields (``*_time_s``, ``resolve_*``).

    python benchmarks/same_rows.py runs/sweep-dask runs/sweep-pool

Prints how many rows were compared, how many are equal field for field, and the largest relative
difference of any number; exits 1 when a shared row differs by more than ``--rel`` (default 1e-9) or
in any string or flag.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path


def read_only_rows(path: Path) -> dict:
    """The rows of ``path`` (a directory or its rows.jsonl) by id, read without repairing the file (a study
    may still be writing it: an unfinished last line is skipped)."""
    path = path / "rows.jsonl" if path.is_dir() else path
    rows = {}
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        rows[row["id"]] = row
    return rows


def wall_clock(key: str) -> bool:
    """Whether ``key`` is a wall-clock field, which differs between any two runs of the same study."""
    return key.endswith("_time_s") or key.startswith("resolve_")


def relative_difference(a, b) -> float:
    """|a - b| / max(|a|, |b|) for numbers (0 when equal, inf for different non-numbers)."""
    if isinstance(a, bool) or isinstance(b, bool) or not isinstance(a, int | float) or not isinstance(b, int | float):
        return 0.0 if a == b else math.inf
    if a == b or (math.isnan(a) and math.isnan(b)):
        return 0.0
    return abs(a - b) / max(abs(a), abs(b))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("first", type=Path, help="a study directory (or its rows.jsonl)")
    parser.add_argument("second", type=Path, help="another one")
    parser.add_argument("--rel", type=float, default=1e-9, help="largest relative difference allowed")
    args = parser.parse_args()
    rows = [read_only_rows(p) for p in (args.first, args.second)]
    shared = sorted(set(rows[0]) & set(rows[1]))
    worst, equal = 0.0, 0
    for key in shared:
        a, b = rows[0][key], rows[1][key]
        fields = (set(a) | set(b)) - {k for k in set(a) | set(b) if wall_clock(k)}
        differences = [relative_difference(a.get(f), b.get(f)) for f in fields]
        worst, equal = max([worst, *differences]), equal + (max(differences, default=0.0) == 0.0)
    print(f"{len(shared)} shared rows ({len(rows[0])} and {len(rows[1])}): {equal} equal field for field, "
          f"largest relative difference {worst:.1e}")  # fmt: skip
    return 0 if shared and worst <= args.rel else 1


if __name__ == "__main__":
    sys.exit(main())
