"""Every docstring example of labframe, microrheo, calib and chainshape runs (doctest).

Modules are discovered with :mod:`pkgutil`, so a new module is covered without editing this file.
A module that cannot be imported for want of an optional dependency (LAMMPS) is skipped with
the reason; any other import error fails. Examples that write files run in a temporary folder.
An example marked ``# doctest: +SKIP`` never runs: it counts as a failure here (make it real
or remove it).
"""

from __future__ import annotations

import doctest
import importlib
import io
import pkgutil

import pytest

PACKAGES = ("labframe", "microrheo", "calib", "chainshape")

#: optional dependencies (the top-level module name) -> how to get them
OPTIONAL = {"lammps": 'the optional LAMMPS engine: pip install -e ".[lammps]"'}

#: modules whose examples are known to fail (strict xfail: a fixed one fails here until its entry
#: is removed); none today
KNOWN_FAILING: dict[str, str] = {}

FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


def _module_names() -> list[str]:
    names = []
    for pkg in PACKAGES:
        mod = importlib.import_module(pkg)
        names.append(pkg)
        names += [m.name for m in pkgutil.walk_packages(mod.__path__, prefix=f"{pkg}.")]
    # ``python -m PKG`` entry points run the command line when imported; they hold no examples
    return sorted(n for n in names if not n.endswith(".__main__"))


def _param(name: str):
    if name in KNOWN_FAILING:
        return pytest.param(name, marks=pytest.mark.xfail(reason=KNOWN_FAILING[name], strict=True))
    return name


def test_every_package_has_examples_to_run():
    """The runner finds the modules and their examples (it would pass vacuously otherwise)."""
    names = _module_names()
    assert {"labframe.records", "microrheo.gser", "calib.percolation"} <= set(names)
    finder = doctest.DocTestFinder()
    with_examples = [
        n for n in names if n.split(".")[0] != "chainshape" and any(
            t.examples for t in finder.find(importlib.import_module(n))
        )
    ]  # fmt: skip
    assert len(with_examples) >= 8


@pytest.mark.parametrize("name", [_param(n) for n in _module_names()])
def test_docstring_examples_run(name, tmp_path, monkeypatch):
    try:
        mod = importlib.import_module(name)
    except ModuleNotFoundError as exc:
        top = (exc.name or "").split(".")[0]
        if top in OPTIONAL:
            pytest.skip(f"{name} needs {top}: {OPTIONAL[top]}")
        raise
    monkeypatch.chdir(tmp_path)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=FLAGS)
    out = io.StringIO()
    skipped = []
    for test in finder.find(mod, name):
        skipped += [
            f"{test.name} line {ex.lineno}: {ex.source.strip()}"
            for ex in test.examples
            if ex.options.get(doctest.SKIP)
        ]
        runner.run(test, out=out.write)
    assert runner.failures == 0, out.getvalue()
    assert skipped == [], "examples marked +SKIP never run:\n" + "\n".join(skipped)
