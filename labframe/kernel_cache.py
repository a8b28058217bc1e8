"""A note on the first use of a module's numba kernels, which compile before they run.

numba compiles a kernel the first time it is called and keeps the machine code in its on-disk
cache (``cache=True``): later processes load it in milliseconds. A fresh install, an update of the
kernel module (any edit invalidates its cache) or a new machine pays the compilation once, which
for a module of many kernels takes a minute or more: without a word, that looks like a hang.

:func:`announce_compilation` says so once per module and process, on the progress channel of
:mod:`labframe.logs` (silent under ``--quiet``), before the kernels first run. It reads numba's
cache index of each kernel (the module object is passed in: this module imports no numba).
"""

from __future__ import annotations

import types

from labframe.logs import progress

__all__ = ["announce_compilation", "uncached_kernels"]

#: modules already looked at in this process (the note is given once)
_seen: set[str] = set()


def uncached_kernels(module: types.ModuleType) -> list[str] | None:
    """Names of the ``cache=True`` numba kernels of ``module`` that numba will compile on their
    next call: no valid entry in numba's on-disk cache (none yet, or the source changed since),
    and not compiled in this process. None when numba's cache cannot be read (its internals
    differ from those of the numba versions this was written for, 0.59-0.68): nothing is known then.
    """
    names = []
    for name, obj in vars(module).items():
        if not _caching_kernel(obj, module) or getattr(obj, "signatures", None):
            continue  # not a caching kernel of this module, or compiled in this process already
        try:
            entries = obj._cache._cache_file._load_index()
        except AttributeError:  # numba's internals changed
            return None
        except Exception:  # an unreadable index: numba recompiles, as for a missing one
            entries = {}
        if not entries:
            names.append(name)
    return names


def announce_compilation(module: types.ModuleType, what: str) -> int:
    """Print one progress line when kernels of ``module`` are about to be compiled.

    Parameters
    ----------
    module : module
        The (imported) module of numba kernels.
    what : str
        What they compute, for the message (e.g. ``"contour"``).

    Returns
    -------
    int
        The number of kernels without a cache entry when the note was given (none of the
        module's kernels has one), else 0 (some cached or compiled in this process, the
        module looked at before in this process, or numba's cache unreadable).
    """
    if module.__name__ in _seen:
        return 0
    _seen.add(module.__name__)
    kernels = [obj for obj in vars(module).values() if _caching_kernel(obj, module)]
    if any(getattr(k, "signatures", None) for k in kernels):
        return 0  # compiled in this process already: past its first use
    missing = uncached_kernels(module)
    # small helpers compiled into their callers never get an entry of their own: the note is
    # for the state after an install or an update of the module, when no kernel has one
    if not missing or len(missing) < len(kernels):
        return 0
    progress(
        f"compiling the {what} kernels for this machine (first use after an install or an "
        "update; this can take a minute or two, once: numba caches them for later runs)"
    )
    return len(missing)


def _caching_kernel(obj, module) -> bool:
    cache = getattr(obj, "_cache", None)
    return (
        cache is not None
        and hasattr(obj, "py_func")
        and obj.__module__ == module.__name__
        and type(cache).__name__ != "NullCache"
    )
