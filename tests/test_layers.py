"""The package's layering: no import cycles, and plotting never reached from the library core."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "flipnlp"
MODULES = sorted(p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__")
PLOTTING = {"plots", "plots_guidance"}
MAY_USE_PLOTTING = {"__main__", "cli", "training"} | PLOTTING  # the CLI (and its entry) and the fit figure


def _is_type_checking(node) -> bool:
    return isinstance(node, ast.If) and getattr(node.test, "id", getattr(node.test, "attr", None)) == "TYPE_CHECKING"


def imports(module: str) -> tuple[set[str], set[str]]:
    """flipnlp modules and outside packages imported anywhere in ``module`` (inside functions too),
    except under ``if TYPE_CHECKING:``."""
    tree = ast.parse((PACKAGE / f"{module}.py").read_text())
    skipped = {id(n) for block in ast.walk(tree) if _is_type_checking(block) for n in ast.walk(block)}
    own, outside = set(), set()
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        names = []
        if isinstance(node, ast.ImportFrom) and node.module:
            if node.module == "flipnlp":
                names = [f"flipnlp.{a.name}" for a in node.names]
            else:
                names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for name in names:
            parts = name.split(".")
            if parts[0] == "flipnlp" and len(parts) > 1 and parts[1] in MODULES:
                own.add(parts[1])
            elif parts[0] != "flipnlp":
                outside.add(parts[0])
    return own - {module}, outside


GRAPH = {m: imports(m) for m in MODULES}


def test_no_import_cycles_not_even_through_imports_inside_functions():
    def visit(module, path):
        for dep in GRAPH[module][0]:
            assert dep not in path, " -> ".join([*path, dep])
            visit(dep, [*path, dep])

    for module in MODULES:
        visit(module, [module])


def test_the_core_never_reaches_matplotlib():
    for module in MODULES:
        if "matplotlib" in GRAPH[module][1]:
            assert module in PLOTTING | {"cli"}, f"{module} imports matplotlib"
    for module in sorted(set(MODULES) - MAY_USE_PLOTTING):
        seen, todo = set(), [module]
        while todo:
            current = todo.pop()
            for dep in GRAPH[current][0] - seen:
                assert dep not in PLOTTING, f"{module} reaches {dep} through {current}"
                seen.add(dep)
                todo.append(dep)


def test_the_graph_sees_lazy_imports():
    # the check is only as good as the graph: adam's lazy import of the torch routes must be in it
    assert "adam_torch" in GRAPH["adam"][0] and "torch" in GRAPH["adam_torch"][1]
    assert "plots" in GRAPH["cli"][0]
