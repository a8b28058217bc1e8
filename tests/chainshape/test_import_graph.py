"""The house plan, checked from the source: the import graph of labframe, microrheo, calib, chainshape.

Every module is parsed with ``ast`` (nothing is imported). An edge ``a -> b`` is an import of
project module ``b`` that runs when ``a`` is imported: a statement at module level (also inside a
module-level ``if``/``try``/``with`` or a class body), not inside a function. Importing
``x.y.z`` runs the packages ``x`` and ``x.y`` too, so it adds edges to them, except to the
importing module's own ancestor packages (those are already being imported).

Checked:

* no import cycle;
* ``labframe`` (the ground floor) imports no client package;
* nothing imports ``microrheo.common`` (the frame's old home);
* a function-local import of a project module exists only where ``LOCAL_IMPORTS_ALLOWED`` says
  why (one test per package, so a package that still has them shows by name).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("labframe", "microrheo", "calib", "chainshape")
CLIENTS = ("microrheo", "calib", "chainshape")

#: (importing module, imported module) -> why the import is inside a function. A command module
#: is loaded by ``chainshape --help`` (all of them, to build the parser); it imports the science
#: it runs only when the command runs, so that the help stays fast (numba, scipy, dask).
_CLI_LAZY = "command module: the science is imported when the command runs (fast --help)"
_CONTOUR_KERNELS = (
    "the numba kernels (numba's import and compilation) load only when engine='numba' runs"
)
_MATPLOTLIB = "plotting module: matplotlib (~0.5 s to import) loads only when a figure is drawn"
LOCAL_IMPORTS_ALLOWED: dict[tuple[str, str], str] = {
    ("chainshape._cli_contour", "chainshape.contour"): _CLI_LAZY,
    ("chainshape._cli_contour", "chainshape.contour.overlay"): _CLI_LAZY,
    ("chainshape._cli_contour", "chainshape.contour.export"): _CLI_LAZY,
    ("chainshape._cli_model", "chainshape.magnetics"): _CLI_LAZY,
    ("chainshape._cli_model", "chainshape.model"): _CLI_LAZY,
    ("chainshape._cli_model", "chainshape.model.fit"): _CLI_LAZY,
    ("chainshape._cli_pipeline", "chainshape.pipeline.compare"): _CLI_LAZY,
    ("chainshape._cli_pipeline", "chainshape.pipeline.demo"): _CLI_LAZY,
    ("chainshape._cli_pipeline", "chainshape.pipeline.feed"): _CLI_LAZY,
    ("chainshape._cli_pipeline", "chainshape.pipeline.records"): _CLI_LAZY,
    ("chainshape._cli_pipeline", "chainshape.pipeline.regime"): _CLI_LAZY,
    ("chainshape._cli_pipeline", "chainshape.pipeline.report"): _CLI_LAZY,
    ("chainshape._cli_pipeline", "chainshape.pipeline.sweep"): _CLI_LAZY,
    ("chainshape._cli_pipeline", "microrheo.io"): _CLI_LAZY,
    ("chainshape.sim._cli", "chainshape.sim.config"): _CLI_LAZY,
    ("chainshape.sim._cli", "chainshape.sim.integrate"): _CLI_LAZY,
    ("chainshape.sim._cli", "chainshape.sim.moduli"): _CLI_LAZY,
    ("chainshape.sim._cli", "chainshape.sim.system"): _CLI_LAZY,
    ("chainshape.sim._cli", "chainshape.sim.units"): _CLI_LAZY,
    ("chainshape.sim._cli_lammps", "chainshape.sim.config"): _CLI_LAZY,
    ("chainshape.sim._cli_lammps", "chainshape.sim.lammps"): _CLI_LAZY,
    ("chainshape.sim._cli_run", "chainshape.sim.config"): _CLI_LAZY,
    ("chainshape.sim._cli_run", "chainshape.sim.frame"): _CLI_LAZY,
    ("chainshape.sim._cli_run", "chainshape.sim.run"): _CLI_LAZY,
    ("chainshape.sim._cli_run", "chainshape.sim.system"): _CLI_LAZY,
    ("chainshape.sim.frame", "chainshape.sim.plots"): _MATPLOTLIB,
    ("microrheo.pipeline", "microrheo.plots"): _MATPLOTLIB,
    ("microrheo.report", "microrheo.plots"): _MATPLOTLIB,
    ("calib.diameter", "labframe.figures"): _MATPLOTLIB,
    ("calib.magnet_compare", "labframe.figures"): _MATPLOTLIB,
    ("chainshape._figures", "labframe.figures"): _MATPLOTLIB,
    ("calib.magnets", "labframe.figures"): _MATPLOTLIB,
    ("calib.field", "labframe.figures"): _MATPLOTLIB,
    ("calib.magnetization", "labframe.figures"): _MATPLOTLIB,
    ("calib.magnetophoresis", "labframe.figures"): _MATPLOTLIB,
    ("calib.percolation", "labframe.figures"): _MATPLOTLIB,
    ("chainshape.contour.centerline", "chainshape.contour._kernels"): _CONTOUR_KERNELS,
    ("chainshape.contour.segment", "chainshape.contour._kernels"): _CONTOUR_KERNELS,
    ("chainshape.contour.extract", "chainshape.contour._kernels"): _CONTOUR_KERNELS,
    ("chainshape.contour.measure", "chainshape.contour._kernels"): _CONTOUR_KERNELS,
    ("microrheo.track", "microrheo._locate_fast"): (
        "the fused locate path imports numba and its kernels: loaded only when a call locates"
    ),
    ("microrheo.track", "microrheo._link_fast"): (
        "our linker imports numba and its kernels: loaded only when a call links"
    ),
}


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for f in sorted((REPO / pkg).rglob("*.py")):
            parts = list(f.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = f
    return mods


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _resolve(importer: str, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = importer.split(".")
    if not _is_package(importer):
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _targets(importer: str, node: ast.AST, *, with_packages: bool = True) -> list[str]:
    """Project modules an import statement loads: the named ones and (``with_packages``) the
    packages above them."""
    names = []
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    elif isinstance(node, ast.ImportFrom):
        mod = _resolve(importer, node)
        names = [mod]
        subs = [f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in MODULES]
        names = subs if (subs and not with_packages) else names + subs
    out = []
    for n in names:
        parts = n.split(".")
        for k in range(1 if with_packages else len(parts), len(parts) + 1):
            m = ".".join(parts[:k])
            if m in MODULES and not importer.startswith(m + ".") and m != importer:
                out.append(m)
    return out


def _is_type_checking_block(node: ast.AST) -> bool:
    test = getattr(node, "test", None) if isinstance(node, ast.If) else None
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(name: str):
    """(top-level targets, function-local targets) of one module."""
    tree = ast.parse(MODULES[name].read_text(encoding="utf-8"))
    top: list[str] = []
    local: list[str] = []

    def walk(node, in_function: bool):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                if in_function:
                    local.extend(_targets(name, child, with_packages=False))
                else:
                    top.extend(_targets(name, child))
            elif isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                walk(child, True)
            elif _is_type_checking_block(child):
                continue  # ``if TYPE_CHECKING:`` imports never run: annotations only
            else:
                walk(child, in_function)

    walk(tree, False)
    return sorted(set(top)), sorted(set(local))


GRAPH = {m: _imports(m) for m in MODULES}


def test_the_graph_is_not_empty():
    # a parser that found nothing would pass every check below
    assert len(MODULES) > 60
    assert "labframe.errors" in GRAPH["chainshape.pipeline.records"][0]


def _find_cycles(edges: dict[str, list[str]]) -> list[list[str]]:
    """Cycles met by a depth-first search (each closed back to its first node)."""
    seen: set[str] = set()
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(m):
        stack.append(m)
        seen.add(m)
        for n in edges.get(m, ()):
            if n in stack:
                found.append(stack[stack.index(n) :] + [n])
            elif n not in seen:
                visit(n)
        stack.pop()

    for m in sorted(edges):
        if m not in seen:
            visit(m)
    return found


def test_cycle_detection_sees_a_cycle():
    edges = {"a": ["b"], "b": ["c", "d"], "c": ["a"], "d": []}
    assert _find_cycles(edges) == [["a", "b", "c", "a"]]
    assert _find_cycles({"a": ["b"], "b": []}) == []


def test_no_import_cycle():
    cycles = _find_cycles({m: top for m, (top, _) in GRAPH.items()})
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_labframe_imports_no_client_package():
    bad = [
        (m, t)
        for m, (top, local) in GRAPH.items()
        if m.split(".")[0] == "labframe"
        for t in top + local
        if t.split(".")[0] in CLIENTS
    ]
    assert not bad, f"the ground floor imports its clients: {bad}"


def test_nothing_imports_microrheo_common():
    bad = [m for m, (top, local) in GRAPH.items() if "microrheo.common" in top + local]
    assert not bad, f"microrheo.common (the frame's old home) is imported by {bad}"


@pytest.mark.parametrize(
    "package", ["labframe", "microrheo", "calib", "chainshape", "chainshape.sim"]
)
def test_function_local_project_imports_only_with_a_reason(package):
    def owner(m):
        return "chainshape.sim" if m.startswith("chainshape.sim") else m.split(".")[0]

    bad = [
        f"{m} -> {t}"
        for m, (_, local) in sorted(GRAPH.items())
        if owner(m) == package
        for t in local
        if (m, t) not in LOCAL_IMPORTS_ALLOWED
    ]
    assert not bad, (
        f"function-local imports of project modules in {package} without a stated reason "
        f"(move them to the top, or add them to LOCAL_IMPORTS_ALLOWED with why): {bad}"
    )


def test_allow_list_names_existing_imports():
    stale = [k for k in LOCAL_IMPORTS_ALLOWED if k[1] not in GRAPH.get(k[0], ((), ()))[1]]
    assert not stale, f"allowed local imports that no longer exist: {stale}"
