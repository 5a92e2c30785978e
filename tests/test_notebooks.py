"""The notebooks run top to bottom (small settings injected), and their headline numbers match docs/results.md."""

import re
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def execute(path: Path):
    book = nbformat.read(path, as_version=4)
    params = [c for c in book.cells if "parameters" in c.metadata.get("tags", [])]
    assert len(params) == 1, "each notebook has one parameters cell"
    params[0].source = "SMALL = True"
    NotebookClient(book, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
    return book


def outputs(book) -> str:
    return "\n".join(o.get("text", "") for c in book.cells if c.cell_type == "code" for o in c.get("outputs", []))


def results_md_ipopt_fuel() -> dict[float, float]:
    text = (ROOT / "docs" / "results.md").read_text()
    fuel = {}
    for cd, body in re.findall(r"### case 1, C_D = ([\d.]+)\n(.*?)(?=\n### |\Z)", text, re.S):
        row = next(line for line in body.splitlines() if line.startswith("| fuel [kg]"))
        fuel[float(cd)] = float(row.strip("|").split("|")[-1])
    return fuel


def test_every_notebook_explains_and_is_committed_with_small_outputs():
    assert len(NOTEBOOKS) == 4
    for path in NOTEBOOKS:
        book = nbformat.read(path, as_version=4)
        code = [c for c in book.cells if c.cell_type == "code"]
        prose = [c for c in book.cells if c.cell_type == "markdown"]
        assert len(prose) >= 2 and sum(len(c.source) for c in prose) > 800, path.name  # it explains, in words
        assert all(c.get("outputs") for c in code[2:]), path.name  # it reads on a repository page, run
        assert path.stat().st_size <= 1_000_000, path.name  # figures as PNG, small
        params = [c for c in code if "parameters" in c.metadata.get("tags", [])]
        assert params[0].source.strip().endswith("SMALL = False")  # the outputs are the full-size run's


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path):
    book = execute(path)
    text = outputs(book)
    assert "Error" not in text
    if path.stem.startswith("01"):
        match = re.search(r"Ipopt fuel \[kg\]: (\{.*\})", text)
        headline = {float(k): float(v) for k, v in re.findall(r"([\d.]+): ([\d.]+)", match.group(1))}
        expected = results_md_ipopt_fuel()
        assert set(expected) == {0.5, 1.0, 1.5}
        # docs/results.md rounds to 0.1 kg (±0.05); Ipopt stops within its tolerance of the optimum, which
        # moves the fuel by about 0.01 kg between runs that stop at different iterates (warm vs cold). 0.15 kg
        # covers both with room; a real regression of the model or the NLP moves it by kilograms.
        for cd, value in expected.items():
            assert headline[cd] == pytest.approx(value, abs=0.15), cd
