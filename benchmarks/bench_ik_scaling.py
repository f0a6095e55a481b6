"""IK step time against the subtask rows (5 to 60) and the joints (7, 14, 21), on generated arms.

    python benchmarks/bench_ik_scaling.py [--steps 1500] [--plot]

Each arm is a generated serial chain of n hinges (axes alternating z, y, x; the same total reach)
with a flange site. One IK step is what `RedundantIk.step` does on the general path: MuJoCo
kinematics at q, the 5 main-task rows (flange x, y and orientation, eq. 21-22), the subtask rows
(3-row position rows of points on evenly spread links, `LinearCondition`s built every step, plus a
remainder of joint rows to reach the row count), the joint-step bounds (eq. 18) and `IkSolver.solve`
(daqp). q follows the step. Prints the median and p99 step time [us] per (joints, rows), the
least-squares slope [us/row] per arm and the ratio of the 60-row to the 5-row time; `--plot` writes
benchmarks/out/ik_scaling.png.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import mujoco
import numpy as np

from nullspace_balance.ik.bounds import JointStepBounds
from nullspace_balance.ik.linear import LinearCondition
from nullspace_balance.ik.solve import IkSolver

ROWS = (5, 10, 20, 30, 40, 50, 60)
JOINTS = (7, 14, 21)
T_S = 0.006
REACH_M = 1.2


def serial_arm_xml(n: int) -> str:
    """MJCF of an n-hinge chain, link length REACH_M / n, axes cycling z, y, x."""
    length = REACH_M / n
    axes = ("0 0 1", "0 1 0", "1 0 0")
    body = f'<site name="flange" pos="0 0 {length:.4f}"/>'
    for i in reversed(range(n)):
        body = (
            f'<body name="link{i + 1}" pos="0 0 {0.0 if i == 0 else length:.4f}">'
            f'<joint name="j{i + 1}" type="hinge" axis="{axes[i % 3]}" range="-2.9 2.9"/>'
            f'<geom type="capsule" fromto="0 0 0 0 0 {length:.4f}" size="0.03" mass="1"/>'
            f"{body}</body>"
        )
    return f"<mujoco><worldbody>{body}</worldbody></mujoco>"


def run(n: int, rows: int, steps: int, seed: int) -> np.ndarray:
    model = mujoco.MjModel.from_xml_string(serial_arm_xml(n))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    q = rng.uniform(-0.8, 0.8, n)
    site = model.site("flange").id
    solver = IkSolver(n, 5)
    bounds = JointStepBounds(np.full(n, -2.9), np.full(n, 2.9), np.full(n, 1.5), T_S)
    n_points = min(rows // 3, n)
    bodies = np.linspace(2, n, max(n_points, 1)).round().astype(int)[:n_points]
    remainder = rows - 3 * n_points  # joint rows (A = selected unit rows) to reach `rows`
    eye = np.eye(n)
    jp, jr = np.zeros((3, n)), np.zeros((3, n))
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    R_d = data.site_xmat[site].reshape(3, 3).copy()
    p0 = data.site_xpos[site].copy()
    targets = [data.xpos[b].copy() for b in bodies]
    times = np.empty(steps)
    quat, rotvec = np.empty(4), np.empty(3)
    clock = time.perf_counter_ns
    for k in range(steps):
        phase = 2.0 * math.pi * k * T_S
        x_d = p0[:2] + 0.02 * np.array([math.cos(phase) - 1.0, math.sin(phase)])
        t0 = clock()
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, jp, jr, site)
        J = np.vstack([jp[:2], jr])
        mujoco.mju_mat2Quat(quat, (R_d @ data.site_xmat[site].reshape(3, 3).T).reshape(-1))
        mujoco.mju_quat2Vel(rotvec, quat, 1.0)
        dx = np.concatenate([0.5 * (x_d - data.site_xpos[site][:2]), 0.5 * rotvec])
        conditions = []
        for b, target in zip(bodies, targets, strict=True):
            mujoco.mj_jacBody(model, data, jp, None, b)
            conditions.append(
                LinearCondition.from_owned_arrays(
                    jp.copy(), 0.1 * (target - data.xpos[b]), 0.1, f"point{b}"
                )
            )
        left = remainder
        while left > 0:  # joint rows in blocks of at most n
            k_rows = min(left, n)
            conditions.append(
                LinearCondition.from_owned_arrays(
                    eye[:k_rows].copy(), np.zeros(k_rows), 0.05, "joints"
                )
            )
            left -= k_rows
        lo, hi = bounds(q)
        step = solver.solve(J, dx, conditions, lo, hi)
        q = q + step.dq_rad
        times[k] = (clock() - t0) / 1e3
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--plot", action="store_true")
    args = parser.parse_args()
    medians: dict[int, list[float]] = {}
    print(f"{'joints':>6s} {'rows':>5s} {'median_us':>10s} {'p99_us':>10s}")
    for n in JOINTS:
        medians[n] = []
        for rows in ROWS:
            times = run(n, rows, args.steps, seed=n)[min(200, args.steps // 4) :]  # warm-up
            med, p99 = float(np.median(times)), float(np.percentile(times, 99))
            medians[n].append(med)
            print(f"{n:6d} {rows:5d} {med:10.1f} {p99:10.1f}")
    print(f"{'joints':>6s} {'slope_us_per_row':>17s} {'t(60)/t(5)':>11s} {'60/5 rows':>10s}")
    for n in JOINTS:
        slope = float(np.polyfit(ROWS, medians[n], 1)[0])
        print(f"{n:6d} {slope:17.3f} {medians[n][-1] / medians[n][0]:11.2f} {60 / 5:10.1f}")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for n in JOINTS:
            ax.plot(ROWS, medians[n], "o-", label=f"{n} joints")
        ax.set_xlabel("subtask rows")
        ax.set_ylabel("IK step, median [us]")
        ax.set_title("IK step time vs subtask rows (generated serial arms)")
        ax.grid(True, alpha=0.3)
        ax.legend()
        out = Path(__file__).parent / "out"
        out.mkdir(exist_ok=True)
        fig.tight_layout()
        fig.savefig(out / "ik_scaling.png", dpi=120)
        print(f"wrote {out / 'ik_scaling.png'}")


if __name__ == "__main__":
    main()
