"""The QP of one IK step as data (paper eq. 14-20): build it, inspect it, hand it to a backend.

One step's problem in least-squares form (the cost of eq. 14/15 stacked as in eq. 20):

    minimise   1/2 ||R dq - s||^2 = 1/2 dq' H dq + g' dq + const,   H = R'R,  g = -R's
    subject to C dq = d                                               (eq. 16, 21: main task)
               lb <= dq <= ub                                         (eq. 18)

with R = [sqrt(damping) I; w_1 A_1; ...; w_l A_l] and s = [0; w_1 a_1; ...; w_l a_l]. When the main
task is moved into the cost (the paper's remedy for an infeasible or ill-conditioned equality, end
of sec. 3), its rows w_main [J_main | dx_main] join R, s right after the damping rows and C, d are
empty. With no subtask at all, the cost is the minimum norm one (A = I, a = 0, w = 1: the
pseudo-inverse step of eq. 11 with q0_dot = 0).

`build_ik_problem` allocates and is meant for tests, users and debugging; `ProblemWorkspace` fills
the same H, g in preallocated arrays for the solver's hot path (`IkSolver`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from nullspace_balance.errors import IkInputError
from nullspace_balance.ik.linear import LinearCondition

__all__ = [
    "DAMPING_ROWS",
    "DEFAULT_MINIMUM_NORM",
    "MAIN_TASK_ROWS",
    "CostBlock",
    "IkProblem",
    "ProblemWorkspace",
    "QpFailure",
    "QpSolution",
    "build_ik_problem",
]

DAMPING_ROWS = "damping"
"""Name of the sqrt(damping) I rows of R (Tikhonov term of eq. 14)."""
MAIN_TASK_ROWS = "main_task"
"""Name of the main-task rows of R when the main task is in the cost (SOFT)."""
DEFAULT_MINIMUM_NORM = "minimum_norm (no subtask)"
"""Name of the A = I, a = 0, w = 1 rows used when the stack gives no condition."""


def _frozen(x: np.ndarray) -> np.ndarray:
    x.setflags(write=False)
    return x


@dataclass(frozen=True)
class CostBlock:
    """Rows [start, stop) of R and s that come from one source (damping, main task, a subtask)."""

    name: str
    start: int
    stop: int
    weight: float


@dataclass(frozen=True, eq=False)
class IkProblem:
    """One IK step's QP (eq. 14-20); every array is read-only.

    R (r, n) [task unit / rad] and s (r,) [task unit]: the weighted least-squares rows of the cost;
    H (n, n) = R'R and g (n,) = -R's: the same cost as 1/2 dq'H dq + g'dq (what QP solvers take);
    C (m, n) and d (m,): equality rows, the main task (J_main, dx_main) in HARD, (0, n) when the
    main task is in the cost; lb, ub (n,) [rad]: the joint-step bounds of eq. 18;
    damping [cost]/[rad^2]: the Tikhonov weight in R's first n rows;
    main_task: the main-task condition as given (J_main, dx_main and its cost weight w_main);
    main_task_in_cost: True for the SOFT problem;
    blocks: which rows of R, s come from which source, in order (`CostBlock`).
    """

    R: np.ndarray
    s: np.ndarray
    H: np.ndarray
    g: np.ndarray
    C: np.ndarray
    d: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    damping: float
    main_task: LinearCondition
    main_task_in_cost: bool
    blocks: tuple[CostBlock, ...]

    @property
    def n_joints(self) -> int:
        """n, the number of unknowns dq."""
        return int(self.H.shape[0])

    @property
    def n_equality_rows(self) -> int:
        """m, the rows of C (5 in HARD for the paper's main task, 0 in SOFT)."""
        return int(self.C.shape[0])

    @property
    def row_names(self) -> tuple[str, ...]:
        """The source of each row of R, s."""
        return tuple(b.name for b in self.blocks for _ in range(b.stop - b.start))

    @property
    def subtask_names(self) -> tuple[str, ...]:
        """The names of the subtask blocks (not damping, not the main task), in stack order."""
        return tuple(b.name for b in self.blocks if b.name not in (DAMPING_ROWS, MAIN_TASK_ROWS))

    def block(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(R rows, s rows) of the first block called `name`; `IkInputError` lists the names."""
        for b in self.blocks:
            if b.name == name:
                return self.R[b.start : b.stop], self.s[b.start : b.stop]
        names = ", ".join(repr(b.name) for b in self.blocks)
        raise IkInputError(f"IkProblem.block: no block {name!r}; blocks: {names}")

    def cost(self, dq_rad: np.ndarray) -> float:
        """1/2 ||R dq - s||^2 [cost]."""
        r = self.R @ np.asarray(dq_rad, dtype=np.float64) - self.s
        return 0.5 * float(r @ r)


def _check_vector(x: object, field: str, n: int) -> np.ndarray:
    try:
        arr = np.array(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise IkInputError(f"build_ik_problem: {field} is not a float array ({exc})") from exc
    if arr.shape != (n,):
        raise IkInputError(f"build_ik_problem: {field} must have shape ({n},), got {arr.shape}")
    if np.isnan(arr).any():
        raise IkInputError(f"build_ik_problem: {field} contains NaN")
    return arr


def build_ik_problem(
    main_task: LinearCondition,
    subtasks: Sequence[LinearCondition],
    dq_min_rad: np.ndarray,
    dq_max_rad: np.ndarray,
    *,
    damping: float,
    main_task_in_cost: bool = False,
) -> IkProblem:
    """The QP of one step (eq. 14-20) from the main-task rows, the weighted subtask conditions
    (eq. 19-20) and the joint-step bounds (eq. 18).

    main_task: J_main (m, n) [task unit / rad] and dx_main (m,) [task unit] (eq. 21-22); its
    weight is w_main, used only when `main_task_in_cost`. damping [cost]/[rad^2] >= 0.
    Raises `IkInputError` on a column count that is not n, NaN bounds or a bad damping.
    """
    if not isinstance(main_task, LinearCondition):
        raise IkInputError("build_ik_problem: main_task must be a LinearCondition")
    n = main_task.n_joints
    try:
        damping = float(damping)
    except (TypeError, ValueError) as exc:
        raise IkInputError(f"build_ik_problem: damping is not a number ({damping!r})") from exc
    if not (math.isfinite(damping) and damping >= 0.0):
        raise IkInputError(f"build_ik_problem: damping must be finite and >= 0, got {damping}")
    lb = _check_vector(dq_min_rad, "dq_min_rad", n)
    ub = _check_vector(dq_max_rad, "dq_max_rad", n)
    for c in subtasks:
        if not isinstance(c, LinearCondition):
            raise IkInputError(
                f"build_ik_problem: subtasks must be LinearConditions, got {type(c).__name__}"
            )
        if c.n_joints != n:
            raise IkInputError(
                f"build_ik_problem: condition {c.name!r} has {c.n_joints} columns, expected {n}"
            )

    sources: list[tuple[str, np.ndarray, np.ndarray, float]] = [
        (DAMPING_ROWS, math.sqrt(damping) * np.eye(n), np.zeros(n), 1.0)
    ]
    if main_task_in_cost:
        w = main_task.weight
        sources.append((MAIN_TASK_ROWS, w * main_task.A, w * main_task.a, w))
    conditions = list(subtasks) or [
        LinearCondition(np.eye(n), np.zeros(n), 1.0, DEFAULT_MINIMUM_NORM)
    ]
    for c in conditions:
        sources.append((c.name, c.weight * c.A, c.weight * c.a, c.weight))
    blocks = []
    start = 0
    for name, A, _a, w in sources:
        blocks.append(CostBlock(name, start, start + A.shape[0], w))
        start += A.shape[0]
    R = np.vstack([A for _n, A, _a, _w in sources])
    s = np.concatenate([a for _n, _A, a, _w in sources])
    H = R.T @ R
    g = -(R.T @ s)
    if main_task_in_cost:
        C, d = np.zeros((0, n)), np.zeros(0)
    else:
        C, d = np.array(main_task.A), np.array(main_task.a)
    return IkProblem(
        R=_frozen(R),
        s=_frozen(s),
        H=_frozen(H),
        g=_frozen(g),
        C=_frozen(C),
        d=_frozen(d),
        lb=_frozen(lb),
        ub=_frozen(ub),
        damping=damping,
        main_task=main_task,
        main_task_in_cost=bool(main_task_in_cost),
        blocks=tuple(blocks),
    )


@dataclass(frozen=True, eq=False)
class QpSolution:
    """A backend's solution: dq_rad (n,) as returned (not yet clipped), status text, iterations."""

    dq_rad: np.ndarray
    status: str
    iterations: int | None = None


@dataclass(frozen=True)
class QpFailure:
    """A backend found no solution: status says why (solver name and exit reason)."""

    status: str
    iterations: int | None = None


class ProblemWorkspace:
    """H and g of `build_ik_problem` filled in place, for n joints (the solver's hot path).

    `fill(conditions)` writes R (as W = [sqrt(damping) I; w_i A_i]) and -s (as Wa) into rows
    preallocated per stack shape and computes H = W'W, g = Wa W without allocating; an unchanged
    condition object (frozen, read-only arrays, e.g. `MinimumNorm`'s) is not copied again.
    `soft(H, g, J, dx, w_main, extra_damping)` adds the main task to them (SOFT). The results
    equal `build_ik_problem`'s H, g up to rounding (the summation order differs).
    """

    def __init__(self, n_joints: int, damping: float) -> None:
        n = int(n_joints)
        self.n_joints = n
        self._damping = float(damping)
        self._sqrt_damping = math.sqrt(self._damping)
        self.H = np.empty((n, n))
        self.g = np.empty(n)
        self._H_empty = np.eye(n) * (1.0 + self._damping)  # A = I, a = 0, w = 1
        self._g_empty = np.zeros(n)
        self.H_soft = np.empty((n, n))
        self.g_soft = np.empty(n)
        self._JtJ = np.empty((n, n))
        self._Jtdx = np.empty(n)
        self._diag = np.arange(n) * (n + 1)  # flat indices of the diagonal
        self._W = np.empty((0, n))
        self._Wa = np.empty(0)
        self._stacked: list[tuple[LinearCondition, int]] = []
        self._shapes: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._allocate(4 * n)

    def _allocate(self, rows: int) -> None:
        n = self.n_joints
        self._stacked = []
        self._W = np.zeros((rows, n))
        self._W.flat[: n * n : n + 1] = self._sqrt_damping
        self._Wa = np.zeros(rows)
        self._shapes = {}

    def fill(self, conditions: Sequence[LinearCondition]) -> tuple[np.ndarray, np.ndarray] | str:
        """(H, g) of eq. 15/20 for `conditions`, or a text naming a condition with a wrong column
        count. The arrays are the workspace's own: valid until the next `fill`."""
        if len(conditions) == 0:
            return self._H_empty, self._g_empty
        n = self.n_joints
        total = 0
        for c in conditions:
            shape = c.A.shape
            if shape[1] != n:
                return f"condition {c.name!r} has {shape[1]} columns, expected {n}"
            total += shape[0]
        rows = n + total  # the first n rows hold sqrt(damping) I (damping term of eq. 14)
        if rows > self._W.shape[0]:
            self._allocate(rows)
        views = self._shapes.get(rows)
        if views is None:  # the row views of this stack shape, made once
            views = (self._W[:rows], self._Wa[:rows])
            self._shapes[rows] = views
        W, Wa = views
        r0 = n
        multiply = np.multiply
        stacked = self._stacked
        for i, c in enumerate(conditions):
            A = c.A
            r1 = r0 + A.shape[0]
            if i < len(stacked):
                entry = stacked[i]
                if entry[0] is c and entry[1] == r0:
                    r0 = r1
                    continue  # the same frozen condition with read-only arrays: rows as is
                stacked[i] = (c, r0)
            else:
                stacked.append((c, r0))
            w = c.weight
            multiply(A, w, out=W[r0:r1])
            multiply(c.a, -w, out=Wa[r0:r1])  # -w a: gives g = -sum w^2 A'a directly
            r0 = r1
        H = self.H
        g = self.g
        np.dot(W.T, W, out=H)
        np.dot(Wa, W, out=g)
        return H, g

    def soft(
        self,
        H: np.ndarray,
        g: np.ndarray,
        J: np.ndarray,
        dx: np.ndarray,
        w2_main: float,
        extra_damping: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """H + w_main^2 J'J + extra_damping I and g - w_main^2 J'dx (main task into the cost)."""
        Hs = self.H_soft
        gs = self.g_soft
        np.dot(J.T, J, out=self._JtJ)
        np.multiply(self._JtJ, w2_main, out=Hs)
        Hs += H
        Hs.flat[self._diag] += extra_damping
        np.dot(dx, J, out=self._Jtdx)
        np.multiply(self._Jtdx, -w2_main, out=gs)
        gs += g
        return Hs, gs
