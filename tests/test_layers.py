"""The package's layering, over every module of every subpackage: no import cycle, no import upwards, plotting
never reached from the library's core, nothing but the CLI importing the CLI, and small modules and functions."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "flipnlp"
# Lowest first: a module may import its own layer and those below, never one above (docs/architecture.md).
LAYERS = [
    ("progress", "methods", "errors", "files", "sections", "case"),  # vocabulary, user errors, files, the case file
    ("model",),  # backends, dynamics, aerodynamics, the MLP
    ("phases", "problem"),  # the scaled problem and its phases
    ("transcription",),  # shooting, collocation, their derivative blocks, the flip window
    ("verification",),  # the independent re-simulation and the verdict
    ("solution",),  # solutions in SI, their files
    ("solvers",),  # Ipopt, Adam, code generation, sensitivities
    ("report",),  # the summary tables
    ("io",),  # run directories, warm starts, exports
    ("studies",),  # batches, sweeps, Pareto fronts, the cross-check, the closed loop
    ("plots",),  # figures
    ("training",),  # the surrogate's training (draws its fit figure)
    ("cli", "__main__"),  # the command line
]
PLOTTING = ("plots",)
MAY_USE_PLOTTING = ("plots", "training", "cli", "__main__")
MAX_MODULE_LINES, MAX_FUNCTION_LINES = 500, 80


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts) or "__init__"


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def layer(module: str) -> int:
    """The index in :data:`LAYERS` of ``module`` (its first dotted part names it)."""
    top = module.split(".")[0]
    for i, names in enumerate(LAYERS):
        if top in names:
            return i
    raise AssertionError(f"flipnlp.{module} is in no layer: add its package to LAYERS")


def _is_type_checking(node) -> bool:
    return isinstance(node, ast.If) and getattr(node.test, "id", getattr(node.test, "attr", None)) == "TYPE_CHECKING"


def resolve(name: str) -> str | None:
    """The flipnlp module a dotted import names (``flipnlp.a.b.C`` → ``a.b``), or None for the package itself."""
    parts = name.split(".")[1:]
    while parts and ".".join(parts) not in MODULES:
        parts.pop()
    return ".".join(parts) or None


def imports(module: str, type_checking: bool = False) -> tuple[set[str], set[str]]:
    """flipnlp modules and outside packages imported anywhere in ``module`` (inside functions too), and under
    ``if TYPE_CHECKING:`` only with ``type_checking``; a subpackage's ``__init__`` counts as what it imports."""
    tree = ast.parse(MODULES[module].read_text())
    blocks = [] if type_checking else [b for b in ast.walk(tree) if _is_type_checking(b)]
    skipped = {id(n) for block in blocks for n in ast.walk(block)}
    own, outside = set(), set()
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        names = []
        if isinstance(node, ast.ImportFrom) and node.module:
            assert node.level == 0, f"flipnlp.{module}: relative import"
            if node.module.split(".")[0] == "flipnlp":
                names = [f"{node.module}.{a.name}" for a in node.names]
            else:
                names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for name in names:
            if name.split(".")[0] == "flipnlp":
                target = resolve(name)
                if target not in (None, "__init__"):
                    own.add(target)
            else:
                outside.add(name.split(".")[0])
    return own - {module}, outside


GRAPH = {m: imports(m) for m in MODULES}
TYPED_GRAPH = {m: imports(m, type_checking=True)[0] for m in MODULES}  # annotations' imports too


def test_every_module_of_every_subpackage_is_seen():
    assert len(MODULES) > 40 and all(layer(m) >= 0 for m in MODULES if m != "__init__")
    nested = [m for m in MODULES if m.count(".") >= 2]
    assert "studies.closed_loop.study" in nested  # two levels down too


def test_no_import_cycles_not_even_through_imports_inside_functions_or_for_annotations():
    def visit(module, path):
        for dep in TYPED_GRAPH[module]:
            assert dep not in path, " -> ".join([*path, dep])
            visit(dep, [*path, dep])

    for module in MODULES:
        visit(module, [module])


def test_no_module_imports_a_layer_above_its_own():
    for module, (own, _) in GRAPH.items():
        if module == "__init__":
            continue  # the public API names what every layer offers, lazily
        for dep in own:
            assert layer(dep) <= layer(module), f"flipnlp.{module} (layer {layer(module)}) imports flipnlp.{dep}"


def test_only_the_cli_imports_the_cli():
    for module, (own, _) in GRAPH.items():
        if any(dep.split(".")[0] == "cli" for dep in own):
            assert module.split(".")[0] in ("cli", "__main__"), f"flipnlp.{module} imports the CLI"


def test_the_core_never_reaches_matplotlib():
    for module, (_, outside) in GRAPH.items():
        if "matplotlib" in outside:
            assert module.split(".")[0] in (*PLOTTING, "cli"), f"flipnlp.{module} imports matplotlib"
    for module in MODULES:
        if module.split(".")[0] in MAY_USE_PLOTTING or module == "__init__":
            continue
        seen, todo = set(), [module]
        while todo:
            current = todo.pop()
            for dep in GRAPH[current][0] - seen:
                assert dep.split(".")[0] not in PLOTTING, f"flipnlp.{module} reaches flipnlp.{dep} via {current}"
                seen.add(dep)
                todo.append(dep)


def test_the_graph_sees_lazy_imports():
    # the checks are only as good as the graph: adam's lazy import of the torch routes must be in it
    assert "solvers.adam_torch" in GRAPH["solvers.adam"][0] and "torch" in GRAPH["solvers.adam_torch"][1]
    assert "plots.run_figures" in GRAPH["cli.solve"][0]  # imported inside cmd_solve
    assert layer("solvers.nlp") > layer("problem") > layer("model.dynamics")


def test_modules_and_functions_are_small():
    for module, path in MODULES.items():
        source = path.read_text()
        assert len(source.splitlines()) <= MAX_MODULE_LINES, f"flipnlp.{module}: over {MAX_MODULE_LINES} lines"
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = node.end_lineno - node.lineno + 1
                assert length <= MAX_FUNCTION_LINES, f"flipnlp.{module}.{node.name}: {length} lines"
