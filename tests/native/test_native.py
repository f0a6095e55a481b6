"""libmujoco called from numba kernels (`nullspace_balance.native`) computes what the bindings do."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from nullspace_balance.config import load_config
from nullspace_balance.model.build import build_model
from nullspace_balance.native import address, function_address, libmujoco_path, mujoco_c

numba = pytest.importorskip("numba")

from nullspace_balance.native.calls import c_call, float_array  # noqa: E402


@numba.njit(cache=True)
def _steps(step1: int, step2: int, m: int, d: int, n: int) -> None:
    for _ in range(n):
        c_call(step1, (m, d))
        c_call(step2, (m, d))


@numba.njit(cache=True)
def _kinematics_and_jacobian(
    fns: np.ndarray, m: int, d: int, qpos_address: int, q: np.ndarray,
    jacp: np.ndarray, jacr: np.ndarray, site: int, rne_out: np.ndarray,
) -> None:  # fmt: skip
    qpos = float_array(qpos_address, q.shape[0])
    qpos[:] = q
    c_call(fns[0], (m, d))
    c_call(fns[1], (m, d))
    c_call(fns[2], (m, d, jacp.ctypes.data, jacr.ctypes.data, np.int32(site)))
    c_call(fns[3], (m, d))
    c_call(fns[4], (m, d, np.int32(0), rne_out.ctypes.data))


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return build_model(load_config())


def test_library_found() -> None:
    assert libmujoco_path() is not None
    assert mujoco_c() is not None
    assert function_address("mj_no_such_function") is None


def test_steps_bitwise_equal_to_bindings(model: mujoco.MjModel) -> None:
    mj = mujoco_c()
    assert mj is not None
    rng = np.random.default_rng(0)
    a, b = mujoco.MjData(model), mujoco.MjData(model)
    q0 = model.qpos0 + 0.2 * rng.standard_normal(model.nq)
    a.qpos[:] = b.qpos[:] = q0
    a.ctrl[:] = b.ctrl[:] = 5.0 * rng.standard_normal(model.nu)
    for _ in range(50):
        mujoco.mj_step1(model, a)
        mujoco.mj_step2(model, a)
    _steps(mj.step1, mj.step2, address(model), address(b), 50)
    assert not np.array_equal(a.qpos, q0)  # it moved
    for field in ("qpos", "qvel", "qacc", "qfrc_bias", "xpos"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field


def test_jacobian_and_bias_bitwise_equal_to_bindings(model: mujoco.MjModel) -> None:
    mj = mujoco_c()
    assert mj is not None
    a, b = mujoco.MjData(model), mujoco.MjData(model)
    q = model.qpos0 + 0.3
    b.qvel[:] = a.qvel[:] = 0.5
    a.qpos[:] = q
    mujoco.mj_kinematics(model, a)
    mujoco.mj_comPos(model, a)
    jacp_a, jacr_a = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, a, jacp_a, jacr_a, 0)
    mujoco.mj_comVel(model, a)
    rne_a = np.zeros(model.nv)
    mujoco.mj_rne(model, a, 0, rne_a)
    fns = np.array([mj.kinematics, mj.com_pos, mj.jac_site, mj.com_vel, mj.rne], dtype=np.int64)
    jacp_b, jacr_b, rne_b = np.zeros((3, model.nv)), np.zeros((3, model.nv)), np.zeros(model.nv)
    _kinematics_and_jacobian(
        fns, address(model), address(b), b.qpos.ctypes.data, q, jacp_b, jacr_b, 0, rne_b
    )
    assert np.array_equal(b.qpos, q)  # written through the address
    assert np.array_equal(jacp_a, jacp_b) and np.array_equal(jacr_a, jacr_b)
    assert np.array_equal(rne_a, rne_b) and np.any(rne_b != 0.0)
    # and the Jacobian is the one of the site: finite differences of its position
    eps = 1e-6
    for j in range(model.nv):
        qp = q.copy()
        qp[j] += eps
        a.qpos[:] = qp
        mujoco.mj_kinematics(model, a)
        forward = a.site_xpos[0].copy()
        qp[j] -= 2 * eps
        a.qpos[:] = qp
        mujoco.mj_kinematics(model, a)
        fd = (forward - a.site_xpos[0]) / (2 * eps)
        np.testing.assert_allclose(jacp_b[:, j], fd, atol=1e-8)
