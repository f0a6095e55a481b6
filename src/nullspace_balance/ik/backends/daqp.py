"""daqp (dual active-set, Arnstrom et al.) called directly on preallocated arrays.

Simple bounds go first in bupper/blower, then the equality rows with sense 5 (daqp's equality flag).
Calling it directly instead of through qpsolvers saves 25-55 us per solve (DESIGN.md sec. 8).
"""

from __future__ import annotations

import ctypes
import functools
import inspect
from ctypes import c_double, c_int, c_void_p
from dataclasses import dataclass
from typing import Any

import numpy as np

from nullspace_balance.errors import IkInputError
from nullspace_balance.ik.backends.base import RawResult, solve_with
from nullspace_balance.ik.problem import IkProblem, QpFailure, QpSolution

NAME = "daqp"

EXITFLAGS: dict[int, str] = {
    1: "optimal",
    2: "soft optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "nonconvex",
    -6: "overdetermined initial active set",
}
"""daqp's exit flags and their meaning."""


def _module() -> Any:
    try:
        import daqp
    except ImportError as exc:
        raise IkInputError(f"solver 'daqp' is not importable ({exc})") from exc
    return daqp


class DaqpWorkspace:
    """daqp.solve on bound and sense arrays allocated once for n joints and m equality rows."""

    name = NAME

    def __init__(self, n: int, m: int) -> None:
        self._solve = _module().solve
        self._n = n
        self._m = m
        self._bu_hard = np.empty(n + m)
        self._bl_hard = np.empty(n + m)
        self._sense_hard = np.zeros(n + m, dtype=c_int)
        self._sense_hard[n:] = 5
        self._bu_soft = np.empty(n)
        self._bl_soft = np.empty(n)
        self._sense_soft = np.zeros(n, dtype=c_int)
        self._C_soft = np.zeros((0, n))

    def _run(self, H: np.ndarray, g: np.ndarray, C: np.ndarray, bu: np.ndarray,
             bl: np.ndarray, sense: np.ndarray) -> RawResult:  # fmt: skip
        try:
            x, _fval, exitflag, info = self._solve(H, g, C, bu, bl, sense)
        except Exception as exc:  # daqp raises on malformed input only; never let it escape
            return None, f"daqp: error ({exc})", None
        iterations = info.get("iterations") if isinstance(info, dict) else None
        if exitflag == 1:
            return x, "daqp: optimal", iterations
        text = EXITFLAGS.get(int(exitflag), "failed")
        return None, f"daqp: {text} (exitflag {exitflag})", iterations

    def solve_hard(
        self,
        H: np.ndarray,
        g: np.ndarray,
        C: np.ndarray,
        d: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
    ) -> RawResult:
        n = self._n
        if C.shape[0] != self._m:
            return None, f"daqp: {C.shape[0]} equality rows, workspace made for {self._m}", None
        bu = self._bu_hard
        bl = self._bl_hard
        bu[:n] = ub  # slice copies: cheaper than np.concatenate(..., out=) on these sizes
        bu[n:] = d
        bl[:n] = lb
        bl[n:] = d
        return self._run(H, g, C, bu, bl, self._sense_hard)

    def solve_hard_written(self, H: np.ndarray, g: np.ndarray, C: np.ndarray) -> RawResult:
        """`solve_hard` where the caller has written the bound arrays `hard_bounds` itself
        (bounds first, then the equality rows' d in both; `ik.kernels.native_rows`)."""
        return self._run(H, g, C, self._bu_hard, self._bl_hard, self._sense_hard)

    @property
    def hard_sense(self) -> np.ndarray:
        """The constraint senses of the HARD problem (bounds 0, equality rows 5)."""
        return self._sense_hard

    @property
    def hard_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(bupper, blower) of the HARD problem, (n + m,) each: [ub; d] and [lb; d]."""
        return self._bu_hard, self._bl_hard

    def solve_soft(self, H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> RawResult:
        self._bu_soft[:] = ub
        self._bl_soft[:] = lb
        return self._run(H, g, self._C_soft, self._bu_soft, self._bl_soft, self._sense_soft)


def workspace(n: int, m: int) -> DaqpWorkspace:
    """A daqp workspace for n joints and m equality rows (`IkInputError` if daqp is missing)."""
    return DaqpWorkspace(n, m)


def solve(problem: IkProblem) -> QpSolution | QpFailure:
    """Solve an `IkProblem` with daqp."""
    return solve_with(DaqpWorkspace(problem.n_joints, problem.n_equality_rows), problem)


# --- daqp_quadprog called directly (`ik.kernels.native_step`): daqp 0.11.0's structs ---
# The layouts of DAQPProblem, DAQPSettings and DAQPResult change between daqp versions; these are
# 0.11.0's (its sdist's csrc/include/types.h and api.h: 80, 136 and 64 bytes on x86-64 / aarch64
# LP64). `quadprog_c` offers the direct call only for that version, and only after
# daqp_default_settings of the loaded library has written exactly the settings below into a
# guarded buffer; tests/ik/test_daqp_direct.py compares it with `daqp.solve` on random problems
# (solution, cost, exit flag, iterations, multipliers; feasible, infeasible, nonconvex).

DIRECT_VERSION = "0.11.0"


class _Problem(ctypes.Structure):
    _fields_ = [
        ("n", c_int), ("m", c_int), ("ms", c_int), ("H", c_void_p), ("f", c_void_p),
        ("A", c_void_p), ("bupper", c_void_p), ("blower", c_void_p), ("sense", c_void_p),
        ("break_points", c_void_p), ("nh", c_int), ("problem_type", c_int),
    ]  # fmt: skip


_DOUBLE_SETTINGS_1 = ("primal_tol", "dual_tol", "zero_tol", "pivot_tol", "progress_tol")
_DOUBLE_SETTINGS_2 = (
    "fval_bound", "eps_prox", "eta_prox", "rho_soft", "rel_subopt", "abs_subopt", "sing_tol",
    "refactor_tol", "time_limit", "w_soft",
)  # fmt: skip
_SETTINGS_FIELDS: tuple[tuple[str, Any], ...] = (
    *((k, c_double) for k in _DOUBLE_SETTINGS_1),
    ("cycle_tol", c_int),
    ("iter_limit", c_int),
    *((k, c_double) for k in _DOUBLE_SETTINGS_2),
    ("eq_reduction", c_int),
    ("presolve", c_int),
)


class _Settings(ctypes.Structure):
    _fields_ = list(_SETTINGS_FIELDS)


class _Result(ctypes.Structure):
    _fields_ = [
        ("x", c_void_p), ("lam", c_void_p), ("fval", c_double), ("soft_slack", c_double),
        ("exitflag", c_int), ("iter", c_int), ("nodes", c_int), ("solve_time", c_double),
        ("setup_time", c_double),
    ]  # fmt: skip


PROBLEM_WORDS = 10  # sizeof / 8 of each struct
SETTINGS_WORDS = 17
RESULT_WORDS = 8
RESULT_EXITFLAG_INT = 8  # int32 index of DAQPResult.exitflag (byte 32)
RESULT_ITER_INT = 9  # ... of .iter (byte 36)


@dataclass(frozen=True, eq=False)
class QuadprogC:
    """daqp_quadprog's address and the DAQPSettings that `daqp.solve` passes by default."""

    function: int  # void daqp_quadprog(DAQPResult*, DAQPProblem*, DAQPSettings*)
    settings: np.ndarray  # (SETTINGS_WORDS,) int64: the struct's bytes


@functools.cache
def quadprog_c() -> QuadprogC | None:
    """daqp's C entry point for the installed daqp 0.11.0 (None for any other version, or if a
    check of the layout fails: then `daqp.solve` stays)."""
    try:
        from importlib.metadata import version

        module = _module()
        if version("daqp") != DIRECT_VERSION:
            return None
        if (ctypes.sizeof(_Problem), ctypes.sizeof(_Settings), ctypes.sizeof(_Result)) != (
            8 * PROBLEM_WORDS, 8 * SETTINGS_WORDS, 8 * RESULT_WORDS,
        ):  # fmt: skip
            return None
        lib = ctypes.CDLL(module.__file__)  # the loaded extension: the same code as daqp.solve
        function = ctypes.cast(lib.daqp_quadprog, c_void_p).value
        defaults = {
            k: p.default
            for k, p in inspect.signature(module.solve).parameters.items()
            if p.default is not inspect.Parameter.empty
        }
        words = np.zeros(SETTINGS_WORDS, dtype=np.int64)
        settings = _Settings.from_buffer(words.data)
        for name, _type in _SETTINGS_FIELDS:
            setattr(settings, name, defaults[name])
        # the library's own defaults land on the same fields, and nowhere past the struct
        guard = np.full(SETTINGS_WORDS + 8, -0x5454545454545455, dtype=np.int64)
        lib.daqp_default_settings.restype = None
        lib.daqp_default_settings(ctypes.c_void_p(guard.ctypes.data))
        if not (
            np.array_equal(guard[:SETTINGS_WORDS], words)
            and (guard[SETTINGS_WORDS:] == -0x5454545454545455).all()
        ):
            return None
    except Exception:
        return None
    if function is None:
        return None
    words.setflags(write=False)
    return QuadprogC(int(function), words)


def problem_words(
    H: np.ndarray, f: np.ndarray, A: np.ndarray, bupper: np.ndarray, blower: np.ndarray,
    sense: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """The DAQPProblem that `daqp.solve(H, f, A, bupper, blower, sense)` builds (no break
    points, a QP), as int64 words; the arrays must stay alive and in place."""
    n = A.shape[1]
    m = bupper.shape[0]
    words = np.zeros(PROBLEM_WORDS, dtype=np.int64)
    problem = _Problem.from_buffer(words.data)
    problem.n, problem.m, problem.ms = n, m, m - A.shape[0]
    problem.H, problem.f = H.ctypes.data, f.ctypes.data
    problem.A = A.ctypes.data if A.shape[0] else None
    problem.bupper, problem.blower = bupper.ctypes.data, blower.ctypes.data
    problem.sense = sense.ctypes.data
    problem.break_points, problem.nh, problem.problem_type = None, 0, 0
    return words


def result_words(x: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """A DAQPResult writing into x and lam, the other fields 0 (as `daqp.solve` starts it)."""
    words = np.zeros(RESULT_WORDS, dtype=np.int64)
    result = _Result.from_buffer(words.data)
    result.x, result.lam = x.ctypes.data, lam.ctypes.data
    return words
