"""Find the Franka Emika Panda's `home` for balancing (DESIGN.md sec. 12; `robots/panda/robot.toml`).

python examples/find_home.py [starts] [seed]

The home must hold the flange up (R_world_flange = I: z up and zero yaw, so the rod's hinges are about
world x and y as the two LQR planes of eq. 1 assume), be at least 0.3 rad inside every joint limit, at a
flange height of 0.5-0.9 m, with the elbow clear of the base and the floor, and with a well-conditioned
5-row main task (eq. 21: world x, y and the three angular rows of the flange Jacobian). A multi-start
SLSQP maximises the smallest singular value of that 5 x 7 Jacobian under these constraints and two that
the scenarios need: an elbow that the nullspace can move (its distance from the shoulder-wrist line, the
radius of the swivel circle, >= 0.15 m) and a flange that can make the +-0.15 m excursions of balancing
while staying 0.2 rad inside the limits. The arm is then turned about joint 1 (and back about joint 7)
so the flange lies on the world +x axis, like the iiwa's; the singular values do not change with that.

Planar homes (joints 3 and 5 at zero, the arm in a vertical plane) exist but all have a nearly straight
elbow: joint 6 cannot pass 3.75 rad, so with the flange up joint 2 leans far and joint 4 stays small
(a 60 x 60 grid of them at 0.5-0.9 m: swivel radius at most 0.118 m, with sigma_min 0.313 at 0.895 m
and joint 2 on its 0.3 rad margin). The chosen home therefore has the arm's plane tilted.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from importlib import resources

import mujoco
import numpy as np
from scipy.optimize import minimize

ROD_MASS_KG = 0.11  # pendulum.mass_kg default: the rod's static load at the flange
PUSH_FORCE_N = 20.0  # the touch scenario's push
GRAVITY_M_S2 = 9.81
MARGIN_RAD = 0.3  # distance from every joint limit at home
HEIGHT_RANGE_M = (0.5, 0.88)  # flange height (0.9 m is the brief's bound; keep off it)
SWIVEL_MIN_M = 0.15  # elbow distance from the shoulder-wrist line
CLEARANCE_MIN_M = 0.10  # links 3-5 from the floor and the base
EXCURSION_M = 0.15  # balancing's flange excursion bound (tests/scenarios)
EXCURSION_MARGIN_RAD = 0.2  # joint-limit margin kept at the end of each excursion


def arm_xml(name: str = "panda") -> str:
    """The robot's MJCF body tree as shipped in the package."""
    path = resources.files("nullspace_balance.model").joinpath("robots", name, "arm.xml")
    return path.read_text()


def standalone_model(body_tree_xml: str) -> mujoco.MjModel:
    """The arm alone on a floor, the pendulum mount left empty (kinematics and static loads only)."""
    xml = (
        '<mujoco><compiler angle="radian" autolimits="true"/>'
        '<default><geom contype="2" conaffinity="1"/></default><worldbody>'
        '<geom name="floor" type="plane" size="3 3 0.05"/>'
        f"{body_tree_xml.replace('${pendulum}', '')}</worldbody></mujoco>"
    )
    return mujoco.MjModel.from_xml_string(xml)


@dataclass(frozen=True)
class HomeReport:
    """The properties of a candidate home that the choice is made on."""

    q_rad: np.ndarray
    sigma_min: float  # smallest singular value of the 5 x 7 main-task Jacobian (m and rad rows)
    p_world_flange_m: np.ndarray
    R_world_flange: np.ndarray
    p_world_elbow_m: np.ndarray
    limit_margin_rad: np.ndarray  # per joint, distance to the nearer limit
    swivel_radius_m: float
    clearance_m: float  # links 3-5 to the floor and the base
    static_torque_nm: np.ndarray  # gravity of the arm + the rod at the flange
    push_torque_nm: np.ndarray  # |J^T F| of a 20 N push on the push point, along the plane normal
    flange_push_torque_nm: np.ndarray  # worst |J^T F|, 20 N at the flange, any xy direction
    excursion_margin_rad: float  # smallest joint-limit margin after the +-0.15 m flange excursions
    plane_normal_world: np.ndarray  # unit normal of the shoulder-elbow-wrist plane


class ArmProbe:
    """Kinematic and static queries on one standalone arm model."""

    def __init__(self, body_tree_xml: str, elbow_body: str = "link4"):
        self.model = standalone_model(body_tree_xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.n = m.njnt
        self.flange = m.site("flange").id
        self.elbow = m.site("elbow").id
        self.elbow_body = m.body(elbow_body).id
        self.q_min_rad = m.jnt_range[:, 0].copy()
        self.q_max_rad = m.jnt_range[:, 1].copy()
        self.shoulder_body = m.body("link2").id
        self.wrist_body = m.body("link6").id

    def forward(self, q_rad: np.ndarray) -> None:
        """Kinematics, COM positions and static bias forces at q (zero velocity)."""
        self.data.qpos[:] = q_rad
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def flange_jacobian(self, q_rad: np.ndarray) -> np.ndarray:
        """(6, n) [linear; angular] Jacobian of the flange site in world coordinates."""
        self.forward(q_rad)
        J = np.zeros((6, self.n))
        mujoco.mj_jacSite(self.model, self.data, J[:3], J[3:], self.flange)
        return J

    def sigma_min(self, q_rad: np.ndarray) -> float:
        """Smallest singular value of the eq. 21 main task S J (rows x, y, rx, ry, rz)."""
        J = self.flange_jacobian(q_rad)[[0, 1, 3, 4, 5]]
        return float(np.linalg.svd(J, compute_uv=False)[-1])

    def orientation_residual(self, q_rad: np.ndarray) -> np.ndarray:
        """Zero iff R_world_flange = I: x, y of the flange z axis and y of its x axis."""
        self.forward(q_rad)
        R = self.data.site_xmat[self.flange].reshape(3, 3)
        return np.array([R[0, 2], R[1, 2], R[1, 0]])

    def flange_m(self, q_rad: np.ndarray) -> np.ndarray:
        self.forward(q_rad)
        return self.data.site_xpos[self.flange].copy()

    def plane_normal_world(self, q_rad: np.ndarray) -> np.ndarray:
        """Unit normal of the plane through shoulder, elbow and wrist, (e - s) x (w - s)."""
        self.forward(q_rad)
        s = self.data.xpos[self.shoulder_body]
        e = self.data.site_xpos[self.elbow]
        w = self.data.xpos[self.wrist_body]
        n = np.cross(e - s, w - s)
        return n / np.linalg.norm(n)

    def swivel_radius_m(self, q_rad: np.ndarray) -> float:
        """Distance of the elbow from the shoulder-wrist line: the radius it can swivel on."""
        self.forward(q_rad)
        s = self.data.xpos[self.shoulder_body]
        w = self.data.xpos[self.wrist_body]
        v = self.data.site_xpos[self.elbow] - s
        u = (w - s) / np.linalg.norm(w - s)
        return float(np.linalg.norm(v - (v @ u) * u))

    def clearance_m(self, q_rad: np.ndarray) -> float:
        """Smallest distance of the link 3-5 capsules to the floor and to the base."""
        self.forward(q_rad)
        m = self.model
        others = [m.geom("floor").id, m.geom("collision_base").id]
        fromto = np.zeros(6)
        dists = [
            mujoco.mj_geomDistance(m, self.data, m.geom(f"collision_link{i}").id, g, 1.0, fromto)
            for i in (3, 4, 5)
            for g in others
        ]
        return float(min(dists))

    def static_torque_nm(self, q_rad: np.ndarray, rod_mass_kg: float) -> np.ndarray:
        """Holding torques: the arm's gravity plus a point mass at the flange (what the free
        hinges pass on: a force, never a moment)."""
        J = self.flange_jacobian(q_rad)
        gravity = self.data.qfrc_bias.copy()
        return gravity + J[:3].T @ np.array([0.0, 0.0, rod_mass_kg * GRAVITY_M_S2])

    def point_torque_nm(
        self, q_rad: np.ndarray, body: int, point_body_m: np.ndarray, force_world_n: np.ndarray
    ) -> np.ndarray:
        """J^T F of a world force on a point given in a body's frame."""
        self.forward(q_rad)
        p = self.data.xpos[body] + self.data.xmat[body].reshape(3, 3) @ point_body_m
        J = np.zeros((3, self.n))
        mujoco.mj_jac(self.model, self.data, J, None, p, body)
        return J.T @ force_world_n

    def push_point_m(self, q_rad: np.ndarray) -> np.ndarray:
        """The middle of link 4's capsule on its surface, on the side a push along +normal meets."""
        self.forward(q_rad)
        m = self.model
        g = m.geom("collision_link4").id
        radius = float(m.geom_size[g][0])
        centre = m.geom_pos[g].copy()  # capsule centre in the body frame (body_pos-free)
        z_world = self.data.xmat[self.elbow_body].reshape(3, 3)[:, 2]
        side = -1.0 if z_world @ self.plane_normal_world(q_rad) > 0.0 else 1.0
        return centre + np.array([0.0, 0.0, side * radius])

    def excursion_margin_rad(self, q_rad: np.ndarray, step_m: float) -> float:
        """Smallest joint-limit margin after moving the flange +-step along x and y, orientation
        held (Gauss-Newton, minimum-norm steps: no nullspace motion)."""
        worst = np.inf
        p0 = self.flange_m(q_rad)
        for dxy in ((step_m, 0.0), (-step_m, 0.0), (0.0, step_m), (0.0, -step_m)):
            target = p0[:2] + np.array(dxy)
            q = np.array(q_rad, dtype=float)
            for _ in range(50):
                residual = np.concatenate(
                    [target - self.flange_m(q)[:2], -self.orientation_residual(q)]
                )
                if np.linalg.norm(residual) < 1e-11:
                    break
                J = self.flange_jacobian(q)
                R = self.data.site_xmat[self.flange].reshape(3, 3)
                # d(residual)/dq of the orientation rows: R02, R12 change with w x z; R10 with w x x
                z, x = R[:, 2], R[:, 0]
                Jw = J[3:]
                dz = np.cross(Jw.T, z).T  # (3, n)
                dx = np.cross(Jw.T, x).T
                A = np.vstack([J[:2], dz[0], dz[1], dx[1]])
                q = q + np.linalg.lstsq(A, residual, rcond=None)[0]
            margin = np.minimum(q - self.q_min_rad, self.q_max_rad - q)
            worst = min(worst, float(margin.min()))
        return worst

    def report(self, q_rad: np.ndarray) -> HomeReport:
        q = np.array(q_rad, dtype=float)
        self.forward(q)
        p_flange = self.data.site_xpos[self.flange].copy()
        R = self.data.site_xmat[self.flange].reshape(3, 3).copy()
        p_elbow = self.data.site_xpos[self.elbow].copy()
        normal = self.plane_normal_world(q)
        push = self.point_torque_nm(q, self.elbow_body, self.push_point_m(q), PUSH_FORCE_N * normal)
        flange_push = np.zeros(self.n)
        for angle in np.linspace(0.0, 2.0 * np.pi, 72, endpoint=False):
            f = PUSH_FORCE_N * np.array([np.cos(angle), np.sin(angle), 0.0])
            tau = self.flange_jacobian(q)[:3].T @ f
            flange_push = np.maximum(flange_push, np.abs(tau))
        return HomeReport(
            q_rad=q,
            sigma_min=self.sigma_min(q),
            p_world_flange_m=p_flange,
            R_world_flange=R,
            p_world_elbow_m=p_elbow,
            limit_margin_rad=np.minimum(q - self.q_min_rad, self.q_max_rad - q),
            swivel_radius_m=self.swivel_radius_m(q),
            clearance_m=self.clearance_m(q),
            static_torque_nm=self.static_torque_nm(q, ROD_MASS_KG),
            push_torque_nm=np.abs(push),
            flange_push_torque_nm=flange_push,
            excursion_margin_rad=self.excursion_margin_rad(q, EXCURSION_M),
            plane_normal_world=normal,
        )


def _constraints(probe: ArmProbe) -> list[dict[str, object]]:
    def inequalities(q: np.ndarray) -> np.ndarray:
        z = probe.flange_m(q)[2]
        R = probe.data.site_xmat[probe.flange].reshape(3, 3)
        return np.array(
            [
                z - HEIGHT_RANGE_M[0],
                HEIGHT_RANGE_M[1] - z,
                R[0, 0] + R[2, 2] - 1.5,  # the upright branch of R = I
                probe.swivel_radius_m(q) - SWIVEL_MIN_M,
                probe.clearance_m(q) - CLEARANCE_MIN_M,
            ]
        )

    return [
        {"type": "eq", "fun": probe.orientation_residual},
        {"type": "ineq", "fun": inequalities},
    ]


def turn_onto_x_axis(probe: ArmProbe, q_rad: np.ndarray) -> np.ndarray:
    """Turn the whole arm about joint 1 so the flange lies on the world +x axis, then undo the
    flange's yaw with joint 7 and polish R_world_flange = I and y = 0 (Gauss-Newton)."""
    q = np.array(q_rad, dtype=float)
    p = probe.flange_m(q)
    azimuth = float(np.arctan2(p[1], p[0]))
    q[0] -= azimuth
    q[-1] += azimuth
    for _ in range(50):
        residual = np.concatenate([probe.orientation_residual(q), [probe.flange_m(q)[1]]])
        if np.max(np.abs(residual)) < 1e-14:
            break
        step = np.zeros_like(q)
        eps = 1e-7
        A = np.zeros((4, q.size))
        for j in range(q.size):
            step[:] = 0.0
            step[j] = eps
            r_j = np.concatenate(
                [probe.orientation_residual(q + step), [probe.flange_m(q + step)[1]]]
            )
            A[:, j] = (r_j - residual) / eps
        q = q - np.linalg.lstsq(A, residual, rcond=None)[0]
    return q


def find_home(starts: int = 150, seed: int = 0) -> HomeReport:
    """Multi-start SLSQP for the best-conditioned admissible home (see the module docstring)."""
    probe = ArmProbe(arm_xml("panda"))
    lo = probe.q_min_rad + MARGIN_RAD
    hi = probe.q_max_rad - MARGIN_RAD
    rng = np.random.default_rng(seed)
    best: HomeReport | None = None
    for _ in range(starts):
        result = minimize(
            lambda q: -probe.sigma_min(q),
            rng.uniform(lo, hi),
            method="SLSQP",
            bounds=list(zip(lo, hi, strict=True)),
            constraints=_constraints(probe),
            options={"maxiter": 300},
        )
        if not result.success:
            continue
        q = turn_onto_x_axis(probe, result.x)
        rep = probe.report(q)
        admissible = (
            rep.limit_margin_rad.min() >= MARGIN_RAD
            and np.max(np.abs(probe.orientation_residual(q))) < 1e-12
            and HEIGHT_RANGE_M[0] <= rep.p_world_flange_m[2] <= HEIGHT_RANGE_M[1] + 1e-9
            and rep.swivel_radius_m >= SWIVEL_MIN_M - 1e-6
            and rep.clearance_m >= CLEARANCE_MIN_M - 1e-6
            and rep.excursion_margin_rad >= EXCURSION_MARGIN_RAD
        )
        if admissible and (best is None or rep.sigma_min > best.sigma_min):
            best = rep
    if best is None:
        raise RuntimeError("no admissible home found; raise the number of starts")
    return best


def iiwa_sigma_min(q_rad: tuple[float, ...] = (0.0, 0.3, 0.0, -0.9, 0.0, -1.2, 0.0)) -> float:
    """The iiwa's main-task sigma_min at its home, for comparison (needs robots/iiwa14)."""
    return ArmProbe(arm_xml("iiwa14")).sigma_min(np.array(q_rad))


def main(argv: list[str]) -> HomeReport:
    starts = int(argv[0]) if argv else 150
    seed = int(argv[1]) if len(argv) > 1 else 0
    rep = find_home(starts, seed)
    np.set_printoptions(precision=4, suppress=True)
    print(f"home_q_rad = [{', '.join(repr(float(v)) for v in rep.q_rad)}]")
    print(f"sigma_min (5-row main task) = {rep.sigma_min:.4f}")
    try:
        print(f"iiwa14 at its home: sigma_min = {iiwa_sigma_min():.4f}")
    except FileNotFoundError:
        print("iiwa14 arm.xml not in this tree: no comparison")
    print(f"push_point_m = {ArmProbe(arm_xml('panda')).push_point_m(rep.q_rad).tolist()}")
    print(f"flange {rep.p_world_flange_m} m, elbow {rep.p_world_elbow_m} m")
    print(f"R_world_flange - I: max {np.abs(rep.R_world_flange - np.eye(3)).max():.1e}")
    print(f"limit margins {rep.limit_margin_rad} rad")
    print(f"swivel radius {rep.swivel_radius_m:.3f} m, clearance {rep.clearance_m:.3f} m")
    print(f"arm-plane normal {rep.plane_normal_world}")
    print(f"static torque (arm + {ROD_MASS_KG} kg rod) {rep.static_torque_nm} Nm")
    print(f"{PUSH_FORCE_N} N push on link 4 {rep.push_torque_nm} Nm")
    print(f"{PUSH_FORCE_N} N at the flange, worst direction {rep.flange_push_torque_nm} Nm")
    print(f"margin after +-{EXCURSION_M} m flange excursions {rep.excursion_margin_rad:.3f} rad")
    return rep


if __name__ == "__main__":
    main(sys.argv[1:])
