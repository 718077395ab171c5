"""The kernel cache is keyed on the whole package: editing one file cannot leave another
file's kernels running with stale constants (numba alone keys on the kernel's own file)."""

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import mwip

PACKAGE = Path(mwip.__file__).resolve().parent


def test_mwip_kernels_use_the_package_wide_locator():
    from mwip.control import _kernels as k

    locator = k.ctrl_step._cache._impl._locator
    assert type(locator).__name__.startswith("Mwip")


def test_a_constant_changed_in_another_file_reaches_a_cached_kernel(tmp_path):
    # A copy of the package whose kernel (in one file) reads a constant from another.
    pkg = tmp_path / "mwip"
    shutil.copytree(PACKAGE, pkg, ignore=shutil.ignore_patterns("__pycache__", "*.nb*"))
    (pkg / "_probe_const.py").write_text("VALUE = 1.0\n")
    (pkg / "_probe_kernel.py").write_text(
        textwrap.dedent(
            """
            from numba import njit
            from ._probe_const import VALUE

            @njit(cache=True)
            def probe():
                return VALUE
            """
        )
    )
    code = "import mwip._probe_kernel as p; print(p.probe())"
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    env.pop("NUMBA_CACHE_DIR", None)

    def run():
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                             text=True, check=True)  # fmt: skip
        return out.stdout.strip()

    assert run() == "1.0"
    assert run() == "1.0"  # from the cache
    (pkg / "_probe_const.py").write_text("VALUE = 2.0\n")  # the kernel's file is untouched
    assert run() == "2.0"


def test_the_compile_notice_comes_on_a_cold_cache_only(tmp_path):
    # A copy of the package with one kernel of its own, compiled into a fresh cache.
    pkg = tmp_path / "mwip"
    shutil.copytree(PACKAGE, pkg, ignore=shutil.ignore_patterns("__pycache__", "*.nb*"))
    (pkg / "_probe_kernel.py").write_text(
        textwrap.dedent(
            """
            from numba import njit

            @njit(cache=True)
            def probe(x):
                return 2.0 * x
            """
        )
    )
    code = textwrap.dedent(
        """
        from mwip._numba_cache import on_first_compile
        import mwip._probe_kernel as p
        with on_first_compile(lambda: print("compiling")):
            print(p.probe(1.5), p.probe(2.5))
        """
    )
    env = dict(os.environ, PYTHONPATH=str(tmp_path), NUMBA_CACHE_DIR=str(tmp_path / "cache"))

    def run():
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                             text=True, check=True)  # fmt: skip
        return out.stdout.split()

    assert run() == ["compiling", "3.0", "5.0"]  # once, before the first compilation
    assert run() == ["3.0", "5.0"]  # loaded from the cache: nothing said


def test_a_cached_kernel_loads_without_numbas_compiler():
    # The parent fills the cache; a fresh process loads the kernels from it without
    # importing numba's compiler registries (array math, linear algebra and its scipy),
    # computes the same numbers, and can still compile a new function afterwards.
    from mwip.control import DSCNDO

    states = mwip.simulate(DSCNDO(), duration=0.5).state
    code = textwrap.dedent(
        """
        import sys
        import mwip
        from mwip.control import DSCNDO

        states = mwip.simulate(DSCNDO(), duration=0.5).state
        heavy = {"numba.np.arraymath", "numba.np.linalg", "scipy.linalg", "cffi"}
        print(sorted(heavy & set(sys.modules)))
        print(states.tobytes().hex())

        import numpy as np
        from numba import njit

        total = njit(lambda a: np.sum(a) + 1.0)
        print(total(np.arange(4.0)), "numba.np.arraymath" in sys.modules)
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)  # fmt: skip
    loaded, numbers, compiled = out.stdout.splitlines()
    assert loaded == "[]"
    assert numbers == states.tobytes().hex()
    assert compiled == "7.0 True"
