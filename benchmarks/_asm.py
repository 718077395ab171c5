"""What a compiled kernel's code shows about SIMD: packed AVX arithmetic and libm calls.

Shared by ``bench_simd.py`` and ``bench_envs.py``, which print it for the lane loop of
:mod:`mwip.plant._lanes` (numba's ``inspect_asm`` and ``inspect_llvm``).
"""

from __future__ import annotations

import re

#: The libm functions numba calls for ``math`` (a call is never vectorised without SVML).
LIBM = {"sin", "cos", "tan", "atan", "atan2", "asin", "exp", "tanh", "cosh", "sinh", "hypot"}


def libm_calls(kernel) -> list[str]:
    """Return the libm functions (or LLVM's intrinsics for them) that ``kernel`` calls."""
    ir = kernel.inspect_llvm(kernel.signatures[0])
    names = {re.sub(r"^llvm\.|\.f64$", "", n) for n in re.findall(r"\bcall [^@]*@([\w.$]+)", ir)}
    return sorted(names & LIBM)


def packed_and_scalar(kernel) -> tuple[int, int]:
    """Count the packed ymm mul/add/sub/div/fmadd and the scalar (sd) ones in ``kernel``'s code."""
    asm = kernel.inspect_asm(kernel.signatures[0])
    packed = len(re.findall(r"\bv(?:mul|add|sub|div|fmadd\w*)pd\s+%ymm", asm))
    scalar = len(re.findall(r"\bv(?:mul|add|sub|div)sd\b", asm))
    return packed, scalar


def simd_line(kernel, name: str) -> str:
    """One line saying whether ``kernel`` (compiled) is vectorised: packed ops, scalar ops, libm."""
    packed, scalar = packed_and_scalar(kernel)
    libm = libm_calls(kernel)
    verdict = "vectorised" if packed > 10 * max(scalar, 1) and not libm else "NOT vectorised"
    return (
        f"{name} assembly: {packed} packed ymm mul/add/sub/div/fmadd, {scalar} scalar ones, "
        f"libm calls in its LLVM IR: {', '.join(libm) if libm else 'none'}: {verdict}"
    )
