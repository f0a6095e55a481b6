"""Optional compiled kernels (numba) of the hot paths: which implementation a run uses.

`[performance] kernels` selects: "python" (numpy only), "numba" (the compiled kernels; refused
when numba is not importable), "auto" (numba when importable, else python). The kernels compute
the same operations as the numpy code they replace, element by element in the same order, so both
paths agree to round-off (tests/sim/test_plant_fast_path.py, tests/sensing/, tests/controller/
test_step_reference.py run both). numba is imported only when a kernel is asked for; compiled
kernels are cached on disk (`cache=True`), so a process pays the compilation once per machine;
loading them still costs a process 0.3-0.7 s at their first use, so the objects that own kernels
`warm_up` them when they are constructed (outside any timed loop).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from typing import Any, TypeVar

from nullspace_balance.errors import ConfigError

KERNEL_MODES: tuple[str, ...] = ("auto", "python", "numba")

F = TypeVar("F", bound=Callable[..., Any])


def numba_available() -> bool:
    """True when numba can be imported (the `[fast]` extra)."""
    return importlib.util.find_spec("numba") is not None


def use_numba(mode: str) -> bool:
    """Whether `mode` ("auto" | "python" | "numba") runs the compiled kernels."""
    if mode == "python":
        return False
    if mode == "numba":
        if not numba_available():
            raise ConfigError(
                'performance.kernels = "numba" needs numba (pip install "nullspace_balance[fast]");'
                ' accepted: "auto", "python", "numba"'
            )
        return True
    if mode == "auto":
        return numba_available()
    raise ConfigError(f"performance.kernels: {mode!r}; accepted: {', '.join(KERNEL_MODES)}")


def jit(fn: F) -> F:
    """numba.njit(cache=True) of `fn` (compiled at its first call; numba must be importable)."""
    import numba

    compiled: F = numba.njit(cache=True, nogil=True)(fn)  # type: ignore[assignment]
    return compiled


def warm_up(kernel: Any, *args: object) -> None:
    """Load (from the disk cache, else compile) `kernel`'s specialisation for the numba types of
    `args` (the arrays and scalars of its real call: same dtypes, layouts, writability), without
    running it: the first real call then finds it in the dispatcher (`kernel.signatures`)."""
    import numba

    kernel.compile(tuple(numba.typeof(a) for a in args))
