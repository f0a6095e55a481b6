"""The inverse-dynamics regressor of the arm: tau = Y(q, qd, qdd) pi + tau_payload (DESIGN.md s. 13).

``pi`` holds the 10 standard inertial parameters of each arm link, in the link's body frame::

    (m, m c_x, m c_y, m c_z, I_xx, I_yy, I_zz, I_xy, I_xz, I_yz)

with ``c`` the centre of mass and ``I`` the inertia about the *link origin* (not the COM): in these
parameters the rigid-body dynamics are linear (Newton-Euler). ``tau_payload`` is what the rest of the
nominal model (the locked rod, a rigid payload on the flange) adds; it does not depend on ``pi``.

The columns of Y come from the nominal MuJoCo model by differences of ``mj_inverse`` with respect to
each parameter. Because the dynamics are affine in ``pi`` (and the map pi -> MuJoCo's body_mass,
body_ipos, body_iquat, body_inertia is inverted exactly here), one difference per column is exact up
to rounding, whatever the step. Only a combination of the columns is identifiable:
:func:`base_parameters` finds it by QR with column pivoting on regressor samples.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import scipy.linalg

from nullspace_balance.errors import IdentificationError
from nullspace_balance.model.build import set_inertia_tensor

__all__ = [
    "LINK_PARAMETER_NAMES",
    "ArmRegressor",
    "BaseParameters",
    "base_parameters",
    "com_inertia_from_parameters",
    "consistency_violations",
    "link_parameters",
    "parameters_from_com_inertia",
    "set_link_parameters",
]

LINK_PARAMETER_NAMES = ("m", "mc_x", "mc_y", "mc_z", "I_xx", "I_yy", "I_zz", "I_xy", "I_xz", "I_yz")
"""The 10 standard parameters of one link (inertia about the link origin, body-frame axes)."""

_N_PAR = len(LINK_PARAMETER_NAMES)
# any step is exact for an affine map; these keep rounding ~1e-12 and every perturbed link physical
_DIFFERENCE_STEP = np.array([1e-2, 1e-3, 1e-3, 1e-3, 1e-4, 1e-4, 1e-4, 1e-5, 1e-5, 1e-5])
_MIN_MASS_KG = 1e-9


def _skew_sq(c: np.ndarray) -> np.ndarray:
    """c^T c I - c c^T: the parallel-axis term per unit mass."""
    return float(c @ c) * np.eye(3) - np.outer(c, c)


def _sym(v: np.ndarray) -> np.ndarray:
    """(xx, yy, zz, xy, xz, yz) -> symmetric 3x3."""
    xx, yy, zz, xy, xz, yz = v
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


def _vec(inertia: np.ndarray) -> np.ndarray:
    """Symmetric 3x3 -> (xx, yy, zz, xy, xz, yz)."""
    i = inertia
    return np.array([i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]])


def parameters_from_com_inertia(
    mass_kg: float, com_m: np.ndarray, inertia_com_kg_m2: np.ndarray
) -> np.ndarray:
    """The 10 parameters from mass, COM and the (6,) inertia about the COM (body-frame axes)."""
    c = np.asarray(com_m, dtype=float)
    inertia_origin = _sym(np.asarray(inertia_com_kg_m2, dtype=float)) + mass_kg * _skew_sq(c)
    return np.concatenate([[mass_kg], mass_kg * c, _vec(inertia_origin)])


def com_inertia_from_parameters(pi: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass_kg, com_m (3,), inertia about the COM (6,), body-frame axes) of one link's 10 params."""
    p = np.asarray(pi, dtype=float)
    m = float(p[0])
    if m <= _MIN_MASS_KG:
        raise IdentificationError(f"link mass {m:.4g} kg is not positive: no COM can be formed")
    c = p[1:4] / m
    inertia_com = _sym(p[4:10]) - m * _skew_sq(c)
    return m, c, _vec(inertia_com)


def link_parameters(model: mujoco.MjModel, body_id: int) -> np.ndarray:
    """The 10 parameters of body `body_id` as compiled in `model`."""
    m = float(model.body_mass[body_id])
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, model.body_iquat[body_id])
    R3 = R.reshape(3, 3)
    inertia_com = R3 @ np.diag(model.body_inertia[body_id]) @ R3.T
    return parameters_from_com_inertia(m, model.body_ipos[body_id].copy(), _vec(inertia_com))


def set_link_parameters(model: mujoco.MjModel, body_id: int, pi: np.ndarray) -> None:
    """Write the 10 parameters into MuJoCo's body_mass, body_ipos, body_iquat (principal axes) and
    body_inertia (principal moments; they may be non-physical, inverse dynamics stays exact)."""
    m, c, inertia_com = com_inertia_from_parameters(pi)
    model.body_mass[body_id] = m
    model.body_ipos[body_id] = c
    set_inertia_tensor(model, body_id, _sym(inertia_com))


def consistency_violations(pi: np.ndarray, link: str) -> list[str]:
    """Physical consistency of one link's parameters: mass > 0, inertia about the COM positive
    definite, triangle inequalities of its principal moments. Empty list: consistent."""
    p = np.asarray(pi, dtype=float)
    if p[0] <= 0.0:
        return [f"{link}: mass {p[0]:.4g} kg <= 0"]
    _, _, inertia_com = com_inertia_from_parameters(p)
    w = np.linalg.eigvalsh(_sym(inertia_com))
    problems = []
    if w[0] <= 0.0:
        problems.append(f"{link}: inertia about the COM not positive definite (moments {w})")
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        if w[i] > w[j] + w[k] + 1e-12:
            problems.append(
                f"{link}: triangle inequality violated ({w[i]:.3g} > {w[j]:.3g} + {w[k]:.3g})"
            )
    return problems


class ArmRegressor:
    """Y(q, qd, qdd) of the arm links of a nominal model (joint order = `joint_names`).

    The model is copied; its joint damping, friction loss and armature are zeroed (rigid-body terms
    only) and its constraints disabled (a locked rod is a rigid payload here, as in the robot's own
    computed-torque model). Unactuated joints (the rod's hinges) are held at zero.
    """

    def __init__(
        self, model: mujoco.MjModel, joint_names: Sequence[str], link_names: Sequence[str]
    ) -> None:
        if len(joint_names) != len(link_names):
            raise IdentificationError(
                f"{len(joint_names)} joints but {len(link_names)} links: one link per joint"
            )
        self._model = model.__copy__()
        m = self._model
        m.dof_damping[:] = 0.0
        m.dof_frictionloss[:] = 0.0
        m.dof_armature[:] = 0.0
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SPRING)
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_DAMPER)
        self._data = mujoco.MjData(m)
        self.link_names = tuple(link_names)
        self.joint_names = tuple(joint_names)
        self._bodies = [m.body(n).id for n in link_names]
        self._qpos_adr = np.array([int(m.joint(n).qposadr[0]) for n in joint_names])
        self._dof_adr = np.array([int(m.joint(n).dofadr[0]) for n in joint_names])
        self._qpos0 = np.zeros(m.nq)
        self._qpos0[:] = m.qpos0  # every other joint (the rod's hinges) at its reference
        self.pi_nominal = np.concatenate([link_parameters(m, b) for b in self._bodies])

    @property
    def n_joints(self) -> int:
        """Number of actuated joints (rows of Y per sample)."""
        return len(self.joint_names)

    @property
    def n_parameters(self) -> int:
        """10 per link."""
        return _N_PAR * len(self._bodies)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """'link3.mc_y' etc., in the order of pi."""
        return tuple(f"{link}.{p}" for link in self.link_names for p in LINK_PARAMETER_NAMES)

    def inverse_dynamics(
        self, q_rad: np.ndarray, qd_rad_s: np.ndarray, qdd_rad_s2: np.ndarray
    ) -> np.ndarray:
        """(N, n) joint torques of the model as it currently is (rows: samples)."""
        q, qd, qdd = (
            np.atleast_2d(np.asarray(a, dtype=float)) for a in (q_rad, qd_rad_s, qdd_rad_s2)
        )
        m, d = self._model, self._data
        out = np.empty(q.shape)
        qpos = self._qpos0.copy()
        qvel = np.zeros(m.nv)
        qacc = np.zeros(m.nv)
        for k in range(q.shape[0]):
            qpos[self._qpos_adr] = q[k]
            qvel[self._dof_adr] = qd[k]
            qacc[self._dof_adr] = qdd[k]
            d.qpos[:] = qpos
            d.qvel[:] = qvel
            d.qacc[:] = qacc
            mujoco.mj_inverse(m, d)
            out[k] = d.qfrc_inverse[self._dof_adr]
        return out

    def with_parameters(self, pi: np.ndarray) -> ArmRegressor:
        """A copy whose model carries the link parameters `pi` (same payload)."""
        other = ArmRegressor.__new__(ArmRegressor)
        other.__dict__.update(self.__dict__)
        other._model = self._model.__copy__()
        other._data = mujoco.MjData(other._model)
        p = np.asarray(pi, dtype=float).reshape(len(self._bodies), _N_PAR)
        for b, row in zip(self._bodies, p, strict=True):
            set_link_parameters(other._model, b, row)
        mujoco.mj_setConst(other._model, other._data)
        other.pi_nominal = np.asarray(pi, dtype=float).reshape(-1).copy()
        return other

    def regressor(
        self, q_rad: np.ndarray, qd_rad_s: np.ndarray, qdd_rad_s2: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(Y (N, n, 10 n_links), tau_payload (N, n)) with tau = Y pi + tau_payload for any pi."""
        m = self._model
        base = self.inverse_dynamics(q_rad, qd_rad_s, qdd_rad_s2)
        n_samples = base.shape[0]
        Y = np.empty((n_samples, self.n_joints, self.n_parameters))
        saved = [
            (
                m.body_mass[b],
                m.body_ipos[b].copy(),
                m.body_iquat[b].copy(),
                m.body_inertia[b].copy(),
            )
            for b in self._bodies
        ]
        try:
            for j, b in enumerate(self._bodies):
                pi_j = self.pi_nominal[_N_PAR * j : _N_PAR * (j + 1)]
                for p in range(_N_PAR):
                    step = np.zeros(_N_PAR)
                    step[p] = _DIFFERENCE_STEP[p]
                    set_link_parameters(m, b, pi_j + step)
                    mujoco.mj_setConst(m, self._data)
                    tau = self.inverse_dynamics(q_rad, qd_rad_s, qdd_rad_s2)
                    Y[:, :, _N_PAR * j + p] = (tau - base) / step[p]
                mass, ipos, iquat, inertia = saved[j]
                m.body_mass[b], m.body_ipos[b], m.body_iquat[b] = mass, ipos, iquat
                m.body_inertia[b] = inertia
        finally:
            for b, (mass, ipos, iquat, inertia) in zip(self._bodies, saved, strict=True):
                m.body_mass[b], m.body_ipos[b], m.body_iquat[b] = mass, ipos, iquat
                m.body_inertia[b] = inertia
            mujoco.mj_setConst(m, self._data)
        payload = base - Y @ self.pi_nominal
        return Y, payload


@dataclass(frozen=True, eq=False)
class BaseParameters:
    """The identifiable combination: beta = pi[independent] + K pi[dependent] (Y pi = Y_b beta).

    ``independent``/``dependent`` index pi; ``K`` is (r, n_par - r); ``projection`` (r, n_par) maps
    pi to beta directly.
    """

    independent: np.ndarray
    dependent: np.ndarray
    K: np.ndarray
    parameter_names: tuple[str, ...]

    @property
    def rank(self) -> int:
        """Number of base parameters."""
        return int(self.independent.size)

    @property
    def projection(self) -> np.ndarray:
        """(r, n_par) matrix B with beta = B pi."""
        n = self.independent.size + self.dependent.size
        B = np.zeros((self.rank, n))
        B[np.arange(self.rank), self.independent] = 1.0
        B[:, self.dependent] = self.K
        return B

    def reduce(self, Y: np.ndarray) -> np.ndarray:
        """The base regressor Y_b = Y[..., independent]."""
        return Y[..., self.independent]

    def describe(self) -> dict[str, list[str]]:
        """Parameters identifiable alone, only in combination, and not at all."""
        K = self.K
        alone = [
            self.parameter_names[i]
            for r, i in enumerate(self.independent)
            if not np.any(np.abs(K[r]) > 1e-9)
        ]
        combined_rows = [r for r in range(self.rank) if np.any(np.abs(K[r]) > 1e-9)]
        in_combination = [self.parameter_names[self.independent[r]] for r in combined_rows]
        used = np.any(np.abs(K) > 1e-9, axis=0) if K.size else np.zeros(0, dtype=bool)
        in_combination += [
            self.parameter_names[i] for i, u in zip(self.dependent, used, strict=True) if u
        ]
        none = [self.parameter_names[i] for i, u in zip(self.dependent, used, strict=True) if not u]
        return {
            "identifiable_alone": alone,
            "identifiable_in_combination": in_combination,
            "not_identifiable": none,
        }

    def combinations(self) -> list[str]:
        """Human-readable beta_r = pi_i + sum k pi_j, one per base parameter."""
        rows = []
        for r, i in enumerate(self.independent):
            terms = [self.parameter_names[i]]
            for c, j in enumerate(self.dependent):
                k = self.K[r, c]
                if abs(k) > 1e-9:
                    terms.append(f"{k:+.4g} {self.parameter_names[j]}")
            rows.append(" ".join(terms))
        return rows


def base_parameters(
    Y: np.ndarray, parameter_names: Sequence[str], *, tolerance: float = 1e-8
) -> BaseParameters:
    """Base parameters of the stacked regressor `Y` ((..., n_par), samples rich enough to show
    the structural rank, e.g. random states): QR with column pivoting of the column-scaled Y,
    rank where |R_ii| < tolerance |R_00|."""
    A = Y.reshape(-1, Y.shape[-1])
    scale = np.linalg.norm(A, axis=0)
    nonzero = scale > tolerance * max(float(scale.max()), 1e-300)
    scale = np.where(nonzero, scale, 1.0)
    As = A / scale
    _, R, piv = scipy.linalg.qr(As, mode="economic", pivoting=True)
    diag = np.abs(np.diag(R))
    rank = int(np.sum(diag > tolerance * diag[0]))
    independent = np.sort(piv[:rank])
    dependent = np.setdiff1d(np.arange(A.shape[1]), independent)
    # K from least squares on the unscaled columns: A_dep = A_ind K^T exactly (to the tolerance)
    K, *_ = np.linalg.lstsq(A[:, independent], A[:, dependent], rcond=None)
    K[np.abs(K) < 1e-10] = 0.0
    return BaseParameters(
        independent=independent,
        dependent=dependent,
        K=np.asarray(K),
        parameter_names=tuple(parameter_names),
    )
