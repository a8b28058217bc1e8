"""labframe.kernel_cache: which numba kernels will compile, and the note said before they do."""

from __future__ import annotations

import importlib.util
import os
import sys

import pytest

from labframe import kernel_cache, logs

pytest.importorskip("numba")

SOURCE = """
from numba import njit


@njit(cache=True)
def add_one(x):
    return x + 1


@njit(cache=True)
def twice(x):
    return 2 * x


@njit(cache=True)
def square(x):
    return x * x


@njit
def not_cached(x):
    return x - 1
"""


def _load(path, name):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def kernel_file(tmp_path, monkeypatch):
    # numba's cache of a module in a writable folder is its __pycache__ there, unless
    # NUMBA_CACHE_DIR points elsewhere (read when a dispatcher is made)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    path = tmp_path / "kmod.py"
    path.write_text(SOURCE)
    yield path
    for name in [n for n in sys.modules if n.startswith("kmod_")]:
        del sys.modules[name]


def test_missing_entries_then_compiled_then_loaded_from_disk(kernel_file, monkeypatch, capsys):
    monkeypatch.setattr(kernel_cache, "_seen", set())
    mod = _load(kernel_file, "kmod_a")
    assert sorted(kernel_cache.uncached_kernels(mod)) == ["add_one", "square", "twice"]
    assert kernel_cache.announce_compilation(mod, "test") == 3
    err = capsys.readouterr().err
    assert "compiling the test kernels" in err
    # once per module and process
    assert kernel_cache.announce_compilation(mod, "test") == 0
    assert capsys.readouterr().err == ""
    assert mod.add_one(1) == 2  # compiled here (and written to the cache)
    assert sorted(kernel_cache.uncached_kernels(mod)) == ["square", "twice"]
    assert mod.twice(2) == 4
    assert mod.square(3) == 9
    # the same file loaded again (as a new process would): entries on disk, nothing to say
    again = _load(kernel_file, "kmod_b")
    assert kernel_cache.uncached_kernels(again) == []
    assert kernel_cache.announce_compilation(again, "test") == 0
    assert capsys.readouterr().err == ""


def test_an_edit_of_the_source_invalidates_the_entries(kernel_file, monkeypatch):
    monkeypatch.setattr(kernel_cache, "_seen", set())
    mod = _load(kernel_file, "kmod_c")
    mod.add_one(1)
    mod.twice(1)
    mod.square(1)
    kernel_file.write_text(SOURCE + "\n# edited\n")
    st = os.stat(kernel_file)
    os.utime(kernel_file, (st.st_atime, st.st_mtime + 10))  # a later modification time
    edited = _load(kernel_file, "kmod_d")
    assert sorted(kernel_cache.uncached_kernels(edited)) == ["add_one", "square", "twice"]


def test_quiet_gives_no_line_but_the_count(kernel_file, monkeypatch, capsys):
    monkeypatch.setattr(kernel_cache, "_seen", set())
    mod = _load(kernel_file, "kmod_e")
    old = logs.set_verbosity(logs.QUIET)
    try:
        assert kernel_cache.announce_compilation(mod, "test") == 3
    finally:
        logs.set_verbosity(old)
    assert capsys.readouterr().err == ""


def test_a_module_with_one_cached_kernel_is_not_announced(kernel_file, monkeypatch, capsys):
    # one of three kernels has an entry (the others, like helpers compiled into their callers,
    # have none): not the state after an install or an update, no note
    monkeypatch.setattr(kernel_cache, "_seen", set())
    mod = _load(kernel_file, "kmod_f")
    mod.add_one(1)
    fresh = _load(kernel_file, "kmod_g")
    assert sorted(kernel_cache.uncached_kernels(fresh)) == ["square", "twice"]
    assert kernel_cache.announce_compilation(fresh, "test") == 0
    assert capsys.readouterr().err == ""


def test_a_module_compiled_in_this_process_is_not_announced(kernel_file, monkeypatch, capsys):
    monkeypatch.setattr(kernel_cache, "_seen", set())
    kernel_file.write_text(SOURCE + "\n# edited\n")  # every entry invalid
    st = os.stat(kernel_file)
    os.utime(kernel_file, (st.st_atime, st.st_mtime + 10))
    edited = _load(kernel_file, "kmod_i")
    edited.square(2)  # compiled here before the first look
    assert kernel_cache.announce_compilation(edited, "test") == 0
    assert capsys.readouterr().err == ""
