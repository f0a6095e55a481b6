"""Linear conditions and the result of one IK step (paper eq. 13, 16, 20).

A subtask contributes a `LinearCondition` ``A_i dq = a_i`` with weight ``w_i`` (eq. 13, stacked as
in eq. 20); the solver returns an `IkStep` that always says in which `IkMode` it was solved.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from nullspace_balance.errors import IkInputError

__all__ = ["IkMode", "IkStep", "LinearCondition"]


class IkMode(enum.Enum):
    """How an IK step was solved."""

    HARD = "hard"
    """Main task as an equality constraint (eq. 16), joint-step bounds (eq. 18)."""
    SOFT = "soft"
    """Main task moved into the cost, heavy weight + damping (the paper's ill-posed remedy)."""
    HOLD = "hold"
    """Both failed (or an input was invalid): dq = clip(0, dq_min, dq_max)."""


_FLOAT64 = np.dtype(np.float64)


def _frozen_float_array(value: object, field: str, ndim: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64, copy=True, order="C")
    except (TypeError, ValueError) as exc:
        raise IkInputError(f"{field}: cannot be converted to a float array ({exc})") from exc
    if arr.ndim != ndim:
        raise IkInputError(f"{field}: expected a {ndim}-D array, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise IkInputError(f"{field}: contains NaN or inf")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class LinearCondition:
    """One weighted linear condition ``A dq = a`` on the joint step (eq. 13, weighted as in eq. 20).

    The solver minimises ``weight**2 * ||A dq - a||^2`` for it. `A` has shape (k, n)
    [task unit / rad], `a` shape (k,) [task unit]; both are copied and made read-only.
    """

    A: np.ndarray
    a: np.ndarray
    weight: float
    name: str = ""

    def __post_init__(self) -> None:
        label = f"LinearCondition {self.name!r}" if self.name else "LinearCondition"
        A = _frozen_float_array(self.A, f"{label}.A", 2)
        a = _frozen_float_array(self.a, f"{label}.a", 1)
        k, n = A.shape
        if k < 1 or n < 1:
            raise IkInputError(f"{label}.A: needs at least one row and one column, got {A.shape}")
        if a.shape != (k,):
            raise IkInputError(
                f"{label}.a: expected shape ({k},) to match A {A.shape}, got {a.shape}"
            )
        try:
            weight = float(self.weight)
        except (TypeError, ValueError) as exc:
            raise IkInputError(f"{label}.weight: not a number ({self.weight!r})") from exc
        if not math.isfinite(weight) or weight < 0.0:
            raise IkInputError(f"{label}.weight: must be finite and >= 0, got {self.weight!r}")
        if not isinstance(self.name, str):
            raise IkInputError(
                f"LinearCondition.name: must be a str, got {type(self.name).__name__}"
            )
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "weight", weight)

    @classmethod
    def from_owned_arrays(
        cls, A: np.ndarray, a: np.ndarray, weight: float, name: str = ""
    ) -> LinearCondition:
        """Per-step constructor for arrays the caller has just built and hands over (no copy).

        When `A` is a float64 (k, n) and `a` a float64 (k,) ndarray, both finite, and `weight` a
        float in [0, inf), the condition takes the arrays as they are (made read-only) instead of
        copying them; the caller must not keep writing to them (or to their base). Anything else
        goes through the validating constructor, so the result and the errors are those of
        ``LinearCondition(A, a, weight, name)``.
        """
        if (
            type(A) is np.ndarray
            and type(a) is np.ndarray
            and A.dtype == _FLOAT64
            and a.dtype == _FLOAT64
            and A.ndim == 2
            and type(weight) is float
            and 0.0 <= weight < math.inf  # False for NaN
            and type(name) is str
        ):
            k, n = A.shape
            # x.x is finite iff x is (or it overflows: then the constructor decides precisely);
            # one test for both arrays
            if k >= 1 and n >= 1 and a.shape == (k,) and math.isfinite(np.vdot(A, A) + a.dot(a)):
                A.setflags(write=False)
                a.setflags(write=False)
                condition = object.__new__(cls)
                # the frozen dataclass's fields, set without its per-field object.__setattr__
                condition.__dict__.update(A=A, a=a, weight=weight, name=name)
                return condition
        return cls(A, a, weight, name)

    @property
    def n_rows(self) -> int:
        """Number of rows k."""
        return int(self.A.shape[0])

    @property
    def n_joints(self) -> int:
        """Number of joints n (columns of A)."""
        return int(self.A.shape[1])


@dataclass(frozen=True)
class IkStep:
    """Result of one IK solve.

    `dq_rad` (n,) is always finite and inside [dq_min, dq_max]; `main_task_residual` is
    ``max|J dq - dx|`` (eq. 16; inf if an input was not finite); `solver_status` names the solver
    outcome and, in SOFT/HOLD, why the previous mode was left; `iterations` is the solver's count
    (None if unknown).
    """

    dq_rad: np.ndarray
    mode: IkMode
    main_task_residual: float
    solver_status: str
    iterations: int | None = None

    @classmethod
    def of(
        cls,
        dq_rad: np.ndarray,
        mode: IkMode,
        main_task_residual: float,
        solver_status: str,
        iterations: int | None,
    ) -> IkStep:
        """The same as ``IkStep(...)`` (the fields are not validated there either), built
        without the frozen dataclass's per-field ``object.__setattr__`` (the hot path)."""
        step = object.__new__(cls)
        step.__dict__.update(
            dq_rad=dq_rad,
            mode=mode,
            main_task_residual=main_task_residual,
            solver_status=solver_status,
            iterations=iterations,
        )
        return step


def hold_step(n_joints: int, reason: str, dq_min_rad: object, dq_max_rad: object) -> IkStep:
    """The HOLD step: dq = clip(0, dq_min, dq_max), 0 where a bound is NaN, inverted or unusable;
    its status names `reason`. Never raises (any bound input is accepted)."""
    dq = np.zeros(n_joints)
    try:
        lo = np.asarray(dq_min_rad, dtype=np.float64)
        hi = np.asarray(dq_max_rad, dtype=np.float64)
        if lo.shape == (n_joints,) and hi.shape == (n_joints,):
            with np.errstate(invalid="ignore"):
                ok = lo <= hi  # False where NaN or inverted
                dq = np.where(ok, np.minimum(np.maximum(dq, lo), hi), 0.0)
    except (TypeError, ValueError):
        pass
    return IkStep(dq, IkMode.HOLD, math.inf, f"hold: {reason}", None)


def check_problem_size(owner: str, n_joints: object, n_main_rows: object) -> None:
    """Refuse a solver size that is not n_joints >= 1 and 1 <= n_main_rows <= n_joints
    (IkInputError naming `owner`'s argument and what is accepted)."""
    if not isinstance(n_joints, int | np.integer) or n_joints < 1:
        raise IkInputError(f"{owner}.n_joints: must be an int >= 1, got {n_joints!r}")
    if not isinstance(n_main_rows, int | np.integer) or not 1 <= n_main_rows <= n_joints:
        raise IkInputError(
            f"{owner}.n_main_rows: must be an int in [1, n_joints={n_joints}], got {n_main_rows!r}"
        )
