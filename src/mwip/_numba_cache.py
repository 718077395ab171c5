"""Numba's on-disk cache, made safe for a package whose kernels share constants.

Numba keys a cached kernel on its own source file only. mwip's kernels read layout
constants defined in other files (``params.PARAM_LAYOUT``, the slots of
``control._kernels``), so after an edit to one file a kernel in another could load
machine code compiled with the old constants and silently compute with a wrong layout.
Here every mwip kernel's cache entry is keyed on the stamps (modification time and size)
of all of mwip's source files instead: any change to the package recompiles every
kernel once. Functions outside mwip keep numba's own locators.

This uses numba's cache-locator hook (``CacheImpl._locator_classes``); if a numba
version lacks it, mwip falls back to numba's default behaviour.

Loading a cached mwip kernel is made light as well. Numba refreshes its compiler before
every cache load (``Cache.load_overload``): it imports and registers the typing and
lowering of everything it can compile, numpy's array math, linear algebra (which imports
``scipy.linalg`` to find a BLAS), cffi, random, typed containers. A kernel loaded from
the cache is machine code that needs none of it, only numba's runtime (the ``NRT_*``
symbols, its allocator) and the symbols numba's hashing adds to LLVM's table when it is
imported (the only registry that adds symbols); loading mwip's kernels does just that,
which halves the warm start of ``mwip simulate`` (``benchmarks/bench_loop.py``). The
code loaded is the same object code, so every number is unchanged. A kernel that does
compile (a cache miss, a new signature) refreshes the compiler as numba always does:
numba's compiler pipeline refreshes it itself. Functions outside mwip load as numba
loads them.

:func:`on_first_compile` lets a caller (the command line, the environments) say that a
kernel is being compiled, which happens only when the cache holds no entry for it:
numba's ``numba:compile`` event fires after the disk cache missed; they say it in the
words of :func:`compile_notice`.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def _package_stamp() -> str:
    h = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*.py")):
        st = path.stat()
        h.update(f"{path.relative_to(_PACKAGE)}:{st.st_mtime_ns}:{st.st_size};".encode())
    return h.hexdigest()


def _install() -> None:
    try:
        from numba.core import caching
    except ImportError:  # pragma: no cover - numba is a core dependency
        return
    base_classes = getattr(getattr(caching, "CacheImpl", None), "_locator_classes", None)
    if base_classes is None:  # pragma: no cover - another numba layout
        return
    if any(getattr(c, "_mwip", False) for c in base_classes):
        return
    stamp = _package_stamp()

    class _PackageStamp:
        _mwip = True

        def get_source_stamp(self):
            return stamp

        @classmethod
        def from_function(cls, py_func, py_file):
            try:
                inside = Path(py_file).resolve().is_relative_to(_PACKAGE)
            except (OSError, ValueError):
                inside = False
            if not inside:
                return None
            return super().from_function(py_func, py_file)

    made = []
    for name in ("UserProvidedCacheLocator", "InTreeCacheLocator", "UserWideCacheLocator"):
        parent = getattr(caching, name, None)
        if parent is not None:
            made.append(type(f"Mwip{name}", (_PackageStamp, parent), {}))
    base_classes[:0] = made
    _install_light_load(caching)


def _install_light_load(caching) -> None:
    cache_class = getattr(caching, "Cache", None)
    numba_load = getattr(cache_class, "load_overload", None)
    if cache_class is None or numba_load is None or getattr(numba_load, "_mwip", False):
        return
    try:
        from numba.core.runtime import rtsys
    except ImportError:  # pragma: no cover - another numba layout: load as numba does
        return
    if not all(
        hasattr(cache_class, n) for n in ("_load_overload", "_guard_against_spurious_io_errors")
    ):
        return  # pragma: no cover - another numba layout: load as numba does

    def load_overload(self, sig, target_context):
        locator = getattr(getattr(self, "_impl", None), "locator", None)
        if not getattr(locator, "_mwip", False):
            return numba_load(self, sig, target_context)
        # What machine code loaded from the cache needs of numba: its runtime, and the
        # symbols numba's hashing adds to LLVM's table when it is first imported.
        rtsys.initialize(target_context)
        import numba.cpython.hashing  # noqa: F401

        with self._guard_against_spurious_io_errors():
            return self._load_overload(sig, target_context)

    load_overload._mwip = True  # type: ignore[attr-defined]
    load_overload.__doc__ = numba_load.__doc__
    cache_class.load_overload = load_overload


def compile_notice(what: str, seconds: float) -> str:
    """Return the line said when ``what`` compiles mwip's kernels (a cold numba cache).

    One wording for every place that says it: the command line on stderr, the
    environments through Gymnasium's logger.

    Parameters
    ----------
    what : str
        What is being compiled (``"the simulator"``).
    seconds : float
        About how long it takes (s), as measured on a shared 2-core machine.

    Returns
    -------
    str
        ``compiling <what> once (about <seconds> s; cached afterwards) ...``.
    """
    return f"compiling {what} once (about {seconds:g} s; cached afterwards) ..."


@contextmanager
def on_first_compile(callback: Callable[[], None]) -> Iterator[None]:
    """Call ``callback()`` once, when the first mwip kernel compiles inside the block.

    Numba compiles a kernel only when neither memory nor the disk cache has it, so the
    callback runs on a cold cache only (a kernel loaded from the cache does not call it).

    Parameters
    ----------
    callback : callable
        Called with no arguments, at most once, before the compilation starts.
    """
    from numba.core import event

    called: list[bool] = []

    class _Listener(event.Listener):
        def on_start(self, ev):
            if called:
                return
            py_func = getattr(ev.data.get("dispatcher"), "py_func", None)
            # A kernel generated with exec has __module__ None.
            if (getattr(py_func, "__module__", None) or "").startswith("mwip."):
                called.append(True)
                callback()

        def on_end(self, ev):
            pass

    with event.install_listener("numba:compile", _Listener()):
        yield


if os.environ.get("MWIP_NUMBA_PER_FILE_CACHE") != "1":
    _install()
