"""Input checks shared by the pendulum design modules: every refusal is a `DesignError` naming the
parameter and what is accepted."""

from __future__ import annotations

import math

import numpy as np

from nullspace_balance.errors import DesignError


def positive_finite(name: str, value: object, *, allow_zero: bool = False) -> float:
    """`value` as a float that is finite and > 0 (>= 0 with `allow_zero`)."""
    what = "a non-negative" if allow_zero else "a positive"
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise DesignError(f"{name} must be {what} finite number, got {value!r}") from exc
    if not math.isfinite(v) or not (v >= 0.0 if allow_zero else v > 0.0):
        raise DesignError(f"{name} must be {what} finite number, got {value!r}")
    return v


def check_finite_matrix(
    name: str, value: object, shape: tuple[int, ...] | None = None
) -> np.ndarray:
    """Return `value` as a float array, refusing non-finite entries or a wrong shape."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DesignError(f"{name} must be a numeric array, got {value!r}") from exc
    if shape is not None and arr.shape != shape:
        raise DesignError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DesignError(f"{name} must contain only finite values, got {arr!r}")
    return arr


def check_state_space(
    A: object, B: object, names: tuple[str, str] = ("A", "B")
) -> tuple[np.ndarray, np.ndarray]:
    """A square (n, n) and B with n rows ((n,) is read as one column), both finite."""
    a_name, b_name = names
    A_arr = check_finite_matrix(a_name, A)
    if A_arr.ndim != 2 or A_arr.shape[0] != A_arr.shape[1]:
        raise DesignError(f"{a_name} must be square, got shape {A_arr.shape}")
    n = A_arr.shape[0]
    B_arr = check_finite_matrix(b_name, B)
    if B_arr.ndim == 1:
        B_arr = B_arr.reshape(n, 1)
    if B_arr.ndim != 2 or B_arr.shape[0] != n:
        raise DesignError(f"{b_name} must have {n} rows, got shape {B_arr.shape}")
    return A_arr, B_arr


def unreachable_unstable_mode(A: np.ndarray, B: np.ndarray) -> complex | None:
    """PBH test: an eigenvalue with |lambda| >= 1 for which rank [A - lambda I, B] < n, or None.

    (A, B) is stabilisable iff None; (A, C) is detectable iff `unreachable_unstable_mode(A.T, C.T)`
    is None (duality)."""
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if abs(lam) >= 1.0 - 1e-9:
            s = np.linalg.svd(np.hstack([A - lam * np.eye(n), B]), compute_uv=False)
            if s[-1] <= 1e-9 * max(1.0, s[0]):
                return complex(lam)
    return None
