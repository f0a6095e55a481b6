"""`nullspace-balance lab`: the real-time loop with a 3D scene in the browser (viser).

What the page has:

- the arm's links, the rod and the tracked sphere, drawn from the MuJoCo model's geoms (capsules,
  cylinders, spheres, boxes) and moved every scene frame from the plant's body poses;
- a transform gizmo on the elbow, the teach device (eq. 23-24): while it is dragged, the elbow
  frame is commanded toward it (twist = `lab.teach_gain_1_s` x (gizmo - elbow), clipped at
  `lab.teach_speed_max_m_s`); released, it goes back to the elbow and the device falls silent;
- a gizmo on the sphere: the tracked obstacle the arm avoids (eq. 26-28);
- "Push": a force on a chosen link, a physical force that the controller learns of only through
  the joint torque sensors (eq. 25);
- sliders for the subtask weights (w_1, w_2, w_3 of eq. 24, 25, 28) and the touch gain c_i: a
  change rebuilds the stack (`controller.stack.build_stack`) between two control steps;
- the LQR weights of eq. 4 (Q_x's diagonal over [angle, rate, r - r0, r_dot] and q_u): "Apply"
  designs both planes anew between two steps; an invalid set or a failed design is refused with
  the reason on the page and the running design stays;
- live plots (the last `lab.plot_window_s` seconds): tilt, obstacle distance, |tau_ext|;
- pause, "drop" (a horizontal force on the rod's tip for `lab.drop_duration_s` knocks it over:
  the supervisor stops and holds the arm) and "restart" (plant and controller rebuilt, the rod
  released at its start tilt again, the page's weights kept); on screen: time, tilt, |tau_ext|,
  obstacle distance, IK mode, the supervisor state, the real-time factor and overruns.

Every browser tab that opens the page is a viser client: all of them see the same scene and GUI.

Loopback only: the server binds 127.0.0.1, and `install_loopback_guard` adds to viser's HTTP /
websocket handshake what viser does not check itself (viser 1.1 accepts any Host and any Origin):
a request must name a loopback Host with the server's port; a websocket upgrade must come from
this server's own Origin, any other request that has an Origin too. Refusals are HTTP 403.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
import types
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from http import HTTPStatus
from typing import Any

import mujoco
import numpy as np

from nullspace_balance.config import Config
from nullspace_balance.controller.stack import StackRequest, build_stack
from nullspace_balance.devices.base import DeviceSample
from nullspace_balance.errors import ConfigError, NullspaceBalanceError
from nullspace_balance.ik.subtasks import HeightHold
from nullspace_balance.live.loop import LiveSummary, RealTimeSession
from nullspace_balance.live.panel import LOOPBACK_NAMES
from nullspace_balance.model.names import PENDULUM_BODY
from nullspace_balance.sim.devices import SimulatedTracker
from nullspace_balance.sim.plant import SimulatedRobot, true_obstacle_distance_m

# the sliders: config key -> (label, min, max, step)
WEIGHT_SLIDERS: Mapping[str, tuple[str, float, float, float]] = {
    "command_weight": ("w1 command (eq. 24)", 0.0, 20.0, 0.1),
    "touch_weight": ("w2 touch (eq. 25)", 0.0, 20.0, 0.1),
    "avoidance_weight": ("w3 avoidance (eq. 28)", 0.0, 300.0, 1.0),
    "touch_gain_rad_per_nm": ("touch gain c [rad/Nm]", 0.0, 0.02, 0.0005),
}
LQR_FIELDS = ("q angle", "q rate", "q r - r0", "q r_dot")  # Q_x's diagonal (eq. 4)
STATUS_RATE_HZ = 5.0  # on-screen text and plot updates per second
TRACE_PERIOD_STEPS = 5  # one plotted sample every this many control steps


# --------------------------------------------------------------------------------------------------
# loopback guard for viser's server


def allowed_hosts(port: int) -> frozenset[str]:
    """Host header values accepted on `port`."""
    return frozenset(f"{name}:{port}" for name in LOOPBACK_NAMES)


def refusal(port: int, headers: Mapping[str, str]) -> str | None:
    """Why a request to the lab on `port` with `headers` is refused, or None if it is accepted."""
    hosts = allowed_hosts(port)
    host = (headers.get("Host") or "").strip().lower()
    if host not in hosts:
        return "Host must be a loopback name with the port"
    origin = headers.get("Origin")
    upgrade = (headers.get("Upgrade") or "").strip().lower() == "websocket"
    if origin is None and upgrade:
        return "a websocket needs the Origin of this page"
    if origin is not None and origin.strip().lower() not in {f"http://{h}" for h in hosts}:
        return "cross-origin requests are refused"
    return None


def install_loopback_guard() -> None:
    """Put `refusal` in front of viser's handshake handler (its `process_request`), for every
    viser server this process starts. Idempotent."""
    from viser.infra import _infra

    if getattr(_infra, "_nullspace_balance_guarded", False):
        return
    real = _infra.websockets
    serve = real.asyncio.server.serve

    def guarded_serve(*args: Any, process_request: Any = None, **kwargs: Any) -> Any:
        def check(connection: Any, request: Any) -> Any:
            port = int(connection.local_address[1])
            why = refusal(port, request.headers)
            if why is not None:
                return connection.respond(HTTPStatus.FORBIDDEN, why + "\n")
            return None if process_request is None else process_request(connection, request)

        return serve(*args, process_request=check, **kwargs)

    server = types.SimpleNamespace(
        serve=guarded_serve, ServerConnection=real.asyncio.server.ServerConnection
    )
    _infra.websockets = types.SimpleNamespace(  # type: ignore[assignment]
        asyncio=types.SimpleNamespace(server=server),
        exceptions=real.exceptions,
        datastructures=real.datastructures,
    )
    _infra._nullspace_balance_guarded = True  # type: ignore[attr-defined]


# --------------------------------------------------------------------------------------------------
# the teach device


class GizmoTeachDevice:
    """The elbow gizmo as a teach device (`devices.base.Device`): while dragged, a twist toward the
    gizmo; otherwise silent (stale after `interaction.device_timeout_s`)."""

    name = "lab_elbow_gizmo"

    def __init__(self, gain_1_s: float, speed_max_m_s: float) -> None:
        self.gain_1_s = gain_1_s
        self.speed_max_m_s = speed_max_m_s
        self.dragging = False
        self.target_m = np.zeros(3)  # the gizmo's position (written by the server's thread)
        self.elbow_m = np.zeros(3)  # where the user sees the elbow (set by the loop each step)

    def twist(self) -> np.ndarray:
        """[v, w]: toward the gizmo at gain x distance, at most speed_max."""
        v = self.gain_1_s * (np.asarray(self.target_m) - self.elbow_m)
        speed = float(np.linalg.norm(v))
        if speed > self.speed_max_m_s:
            v *= self.speed_max_m_s / speed
        return np.concatenate([v, np.zeros(3)])

    def latest(self, t_s: float) -> DeviceSample | None:
        return DeviceSample(t_s, self.twist()) if self.dragging else None


def lab_stack(robot: SimulatedRobot, teach: GizmoTeachDevice) -> StackRequest:
    """As `live`: touch, avoidance of the tracked sphere and the elbow command."""
    return StackRequest(
        teach_device=teach,
        touch=True,
        tracker=SimulatedTracker(robot),
        pause_touch_while_teaching=True,
    )


def with_weights(config: Config, weights: Mapping[str, float]) -> Config:
    """`config` with `[interaction]` keys replaced (validated: a ConfigError names the key)."""
    unknown = set(weights) - set(WEIGHT_SLIDERS)
    if unknown:
        raise ConfigError(
            f"lab weights: unknown {sorted(unknown)}; accepted: {list(WEIGHT_SLIDERS)}"
        )
    data = config.to_dict()
    data["interaction"].update({k: float(v) for k, v in weights.items()})
    try:
        return Config.model_validate(data)
    except Exception as exc:
        raise ConfigError(f"lab weights {dict(weights)}: {exc}".splitlines()[0]) from None


def install_weights(session: RealTimeSession, weights: Mapping[str, float]) -> None:
    """Rebuild the session's stack with `weights`, keeping the height the height hold keeps."""
    config = with_weights(session.config, weights)
    controller = session.controller
    old = controller.subtasks
    z0 = next((s.z0_m for s in old if isinstance(s, HeightHold)), None)
    stack = build_stack(config, controller.kinematics, session.robot.description, session.request)
    if z0 is not None:
        stack = [
            HeightHold(z0, s.weight, s.gain) if isinstance(s, HeightHold) else s for s in stack
        ]
    controller.subtasks = stack


# --------------------------------------------------------------------------------------------------
# the scene


def revolved_mesh(profile: np.ndarray, segments: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A surface of revolution about z: `profile` rows (rho, z) from bottom to top."""
    angles = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    rings = [
        np.column_stack([rho * np.cos(angles), rho * np.sin(angles), np.full(segments, z)])
        for rho, z in profile
    ]
    vertices = np.concatenate(rings).astype(np.float32)
    faces = []
    for i in range(len(profile) - 1):
        for j in range(segments):
            a, b = i * segments + j, i * segments + (j + 1) % segments
            c, d = a + segments, b + segments
            faces += [(a, b, d), (a, d, c)]
    return vertices, np.array(faces, dtype=np.uint32)


def capsule_mesh(radius_m: float, half_length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A capsule along z (MuJoCo's: a cylinder of half-length h with hemispheres)."""
    phi = np.linspace(-math.pi / 2, math.pi / 2, 13)
    lower = [(radius_m * math.cos(p), -half_length_m + radius_m * math.sin(p)) for p in phi[:7]]
    upper = [(radius_m * math.cos(p), half_length_m + radius_m * math.sin(p)) for p in phi[6:]]
    return revolved_mesh(np.array(lower + upper))


def cylinder_mesh(radius_m: float, half_length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder along z."""
    h = half_length_m
    return revolved_mesh(np.array([(0.0, -h), (radius_m, -h), (radius_m, h), (0.0, h)]))


def _rgb(rgba: np.ndarray) -> tuple[int, int, int]:
    return (int(255 * rgba[0]), int(255 * rgba[1]), int(255 * rgba[2]))


def scene_bodies(model: mujoco.MjModel, obstacle_body: int) -> list[int]:
    """Bodies drawn: every body with a geom except the world and the untracked obstacles."""
    bodies = sorted({int(b) for b in model.geom_bodyid if b != 0})
    return [b for b in bodies if model.body_mocapid[b] < 0 or b == obstacle_body]


def add_model_geoms(server: Any, model: mujoco.MjModel, bodies: list[int]) -> dict[int, Any]:
    """One scene frame per body with its geoms as children; the frames by body id."""
    frames: dict[int, Any] = {}
    for b in bodies:
        frames[b] = server.scene.add_frame(f"/model/b{b}", show_axes=False)
    for g in range(model.ngeom):
        b = int(model.geom_bodyid[g])
        if b not in frames:
            continue
        kind = int(model.geom_type[g])
        size = model.geom_size[g]
        name = f"/model/b{b}/g{g}"
        pose = dict(wxyz=tuple(model.geom_quat[g]), position=tuple(model.geom_pos[g]))
        color = _rgb(model.geom_rgba[g])
        opacity = float(model.geom_rgba[g][3]) if model.geom_rgba[g][3] < 1.0 else None
        if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            v, f = capsule_mesh(size[0], size[1])
            server.scene.add_mesh_simple(name, v, f, color=color, opacity=opacity, **pose)
        elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
            v, f = cylinder_mesh(size[0], size[1])
            server.scene.add_mesh_simple(name, v, f, color=color, opacity=opacity, **pose)
        elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            server.scene.add_icosphere(
                name, radius=float(size[0]), color=color, opacity=opacity, **pose
            )
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            server.scene.add_box(
                name, color=color, dimensions=tuple(2 * size), opacity=opacity, **pose
            )
    return frames


# --------------------------------------------------------------------------------------------------
# the application


@dataclass
class _Requests:
    """What the page asked for since the last control step (written by the server's threads)."""

    weights: dict[str, float] | None = None
    lqr: tuple[list[float], float] | None = None
    reset: bool = False
    drop: bool = False
    obstacle_m: np.ndarray | None = None


class Traces:
    """The plotted signals over a rolling window: time [s], tilt alpha / beta [deg], obstacle
    distance [m], |tau_ext| [Nm]."""

    def __init__(self, window_s: float, period_s: float) -> None:
        n = max(2, math.ceil(window_s / period_s) + 1)
        self.columns: tuple[deque[float], ...] = tuple(deque(maxlen=n) for _ in range(5))

    def add(self, t_s: float, tilt_deg: Sequence[float], distance_m: float, tau_nm: float) -> None:
        for column, value in zip(
            self.columns, (t_s, tilt_deg[0], tilt_deg[1], distance_m, tau_nm), strict=True
        ):
            column.append(float(value))

    def clear(self) -> None:
        for column in self.columns:
            column.clear()

    def arrays(self) -> tuple[np.ndarray, ...]:
        """(t, alpha, beta, distance, tau) as float arrays (at least two samples each)."""
        if len(self.columns[0]) < 2:
            return tuple(np.zeros(2) for _ in self.columns)
        return tuple(np.array(c, dtype=float) for c in self.columns)


class LabApp:
    """The viser server, its scene and GUI, and the real-time session it drives."""

    def __init__(
        self, config: Config, *, seed: int = 0, port: int = 8080, real_time: bool = True
    ) -> None:
        import viser

        install_loopback_guard()
        self.config = config
        c = config.lab
        self.teach = GizmoTeachDevice(c.teach_gain_1_s, c.teach_speed_max_m_s)
        self.session = RealTimeSession(
            config, lambda robot: lab_stack(robot, self.teach), seed=seed, real_time=real_time
        )
        self.paused = False
        self.weights = {k: float(getattr(config.interaction, k)) for k in WEIGHT_SLIDERS}
        self.lqr_weights: tuple[list[float], float] = (
            [float(q) for q in config.control.lqr_q_diag],
            float(config.control.lqr_q_u),
        )
        self.lqr_message = ""
        self.drop_until_s = -math.inf  # simulated time until which the rod is knocked
        self.traces = Traces(c.plot_window_s, TRACE_PERIOD_STEPS * config.control.sample_time_s)
        self._lock = threading.Lock()
        self._requests = _Requests()
        self.server = viser.ViserServer(
            host="127.0.0.1", port=port, label="nullspace_balance lab", verbose=False
        )
        self.url = f"http://127.0.0.1:{self.server.get_port()}/"
        self._build_scene()
        self._build_gui()

    # scene and GUI ---------------------------------------------------------------------------
    def _build_scene(self) -> None:
        server, robot = self.server, self.session.robot
        model = robot.model
        server.scene.set_up_direction("+z")
        server.scene.add_grid("/floor", width=2.0, height=2.0, cell_size=0.1, position=(0, 0, 0))
        obstacle_body = int(model.body("obstacle").id)
        self.bodies = scene_bodies(model, obstacle_body)
        self.frames = add_model_geoms(server, model, self.bodies)
        truth = robot.truth()
        # the camera of the videos ([video]): looking at the point between the base and the rod's tip
        v = self.config.video
        look_at = 0.5 * (robot.data.xpos[1] + truth.p_world_flange_m)
        look_at[2] += 0.25 * self.config.pendulum.length_m
        az, el = math.radians(v.camera_azimuth_deg), math.radians(v.camera_elevation_deg)
        forward = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        server.initial_camera.look_at = tuple(look_at)
        server.initial_camera.position = tuple(look_at - 1.35 * v.camera_distance_m * forward)
        server.initial_camera.fov = math.radians(50.0)
        self.elbow_gizmo = server.scene.add_transform_controls(
            "/gizmo/elbow",
            scale=0.25,
            disable_rotations=True,
            position=tuple(truth.p_world_elbow_m),
        )
        self.obstacle_gizmo = server.scene.add_transform_controls(
            "/gizmo/obstacle",
            scale=0.2,
            disable_rotations=True,
            position=tuple(self.session.obstacle0_m),
        )
        teach = self.teach

        @self.elbow_gizmo.on_update
        def _(event: Any) -> None:  # phase "start" (grabbed), "update", "end" (released)
            teach.target_m = np.array(self.elbow_gizmo.position, dtype=float)
            teach.dragging = getattr(event, "phase", "update") != "end"

        @self.obstacle_gizmo.on_update
        def _(_: Any) -> None:
            with self._lock:
                self._requests.obstacle_m = np.array(self.obstacle_gizmo.position, dtype=float)

        self._update_scene()

    def _build_gui(self) -> None:
        gui, c = self.server.gui, self.config.lab
        self.status = gui.add_markdown("starting ...")
        with gui.add_folder("Plots"):
            self.plots = self._add_plots()
        with gui.add_folder("Session"):
            self.pause_button = gui.add_button("Pause")
            self.drop_button = gui.add_button("Drop (knock the rod over)")
            self.reset_button = gui.add_button("Restart (rebuild, release the rod)")
        with gui.add_folder("Subtask weights"):
            self.sliders = {
                key: gui.add_slider(label, lo, hi, step, self.weights[key])
                for key, (label, lo, hi, step) in WEIGHT_SLIDERS.items()
            }
        with gui.add_folder("LQR weights (eq. 4)"):
            q0, qu0 = self.lqr_weights
            self.lqr_inputs = [
                gui.add_number(label, q, min=0.0, step=0.1)
                for label, q in zip(LQR_FIELDS, q0, strict=True)
            ]
            self.lqr_qu_input = gui.add_number("q_u", qu0, min=0.0, step=0.01)
            self.lqr_button = gui.add_button("Apply LQR weights")
            self.lqr_text = gui.add_markdown(self._lqr_design_text())
        with gui.add_folder("Push (sensed only by the torque sensors)"):
            links = list(self.session.robot.spec.links)
            self.push_on = gui.add_checkbox("push", False)
            self.push_link = gui.add_dropdown(
                "link", links, initial_value=self.session.robot.spec.push_body
            )
            m = c.push_force_max_n
            self.push_force = gui.add_vector3(
                "force [N]", (0.0, 20.0, 0.0), min=(-m, -m, -m), max=(m, m, m), step=1.0
            )

        @self.pause_button.on_click
        def _(_: Any) -> None:
            self.paused = not self.paused
            self.pause_button.label = "Resume" if self.paused else "Pause"

        @self.reset_button.on_click
        def _(_: Any) -> None:
            with self._lock:
                self._requests.reset = True

        @self.drop_button.on_click
        def _(_: Any) -> None:
            with self._lock:
                self._requests.drop = True

        @self.lqr_button.on_click
        def _(_: Any) -> None:
            q = [float(field.value) for field in self.lqr_inputs]
            with self._lock:
                self._requests.lqr = (q, float(self.lqr_qu_input.value))

        for key, slider in self.sliders.items():

            def changed(_: Any, key: str = key, slider: Any = slider) -> None:
                with self._lock:
                    weights = dict(self._requests.weights or self.weights)
                    weights[key] = float(slider.value)
                    self._requests.weights = weights

            slider.on_update(changed)

    def _add_plots(self) -> dict[str, Any]:
        """Three uPlot charts (no plotly needed): tilt, obstacle distance, |tau_ext|."""
        gui = self.server.gui
        data = self.traces.arrays()
        time_axis: Any = {"label": "t [s]"}
        return {
            "tilt": gui.add_uplot(
                (data[0], data[1], data[2]),
                (
                    time_axis,
                    {"label": "alpha [deg]", "stroke": "red"},
                    {"label": "beta [deg]", "stroke": "blue"},
                ),
                title="tilt [deg]",
                scales={"x": {"time": False}},
                aspect=2.0,
            ),
            "distance": gui.add_uplot(
                (data[0], data[3]),
                (time_axis, {"label": "distance [m]", "stroke": "green"}),
                title="obstacle distance [m]",
                scales={"x": {"time": False}},
                aspect=2.0,
            ),
            "tau": gui.add_uplot(
                (data[0], data[4]),
                (time_axis, {"label": "|tau_ext| [Nm]", "stroke": "purple"}),
                title="|tau_ext| [Nm]",
                scales={"x": {"time": False}},
                aspect=2.0,
            ),
        }

    def _lqr_design_text(self) -> str:
        """The running design's gains (per plane, u = k^T x) and the last refusal, if any."""
        bal = self.session.controller.balance
        k_a = ", ".join(f"{v:.3g}" for v in bal.lqr_alpha.k)
        rho = max(bal.lqr_alpha.spectral_radius, bal.lqr_beta.spectral_radius)
        text = f"k_alpha = [{k_a}]  \nspectral radius {rho:.4f}"
        return text + (f"  \n**refused:** {self.lqr_message}" if self.lqr_message else "")

    def _update_plots(self) -> None:
        t, alpha, beta, distance, tau = self.traces.arrays()
        self.plots["tilt"].data = (t, alpha, beta)
        self.plots["distance"].data = (t, distance)
        self.plots["tau"].data = (t, tau)

    def _trace(self) -> None:
        s = self.session
        step = s.last_step
        tau = float(np.linalg.norm(step.tau_ext_nm)) if step is not None else 0.0
        self.traces.add(
            s.truth.t_s,
            np.degrees(s.truth.tilt_rad),
            true_obstacle_distance_m(s.robot),
            tau,
        )

    def _update_scene(self) -> None:
        d = self.session.robot.data
        with self.server.atomic():
            for b, frame in self.frames.items():
                frame.position = tuple(d.xpos[b])
                frame.wxyz = tuple(d.xquat[b])
            if not self.teach.dragging:  # released: the gizmo sits on the elbow again
                self.elbow_gizmo.position = tuple(self.session.truth.p_world_elbow_m)

    def _update_status(self) -> None:
        s = self.session
        step = s.last_step
        tilt = np.degrees(s.truth.tilt_rad)
        tau = float(np.linalg.norm(step.tau_ext_nm)) if step is not None else 0.0
        mode = step.ik.mode.name if step is not None else "-"
        state = s.controller.supervisor.reason.value
        self.status.content = (
            f"**t** {s.truth.t_s:.2f} s &nbsp; **tilt** {tilt[0]:+.2f} {tilt[1]:+.2f} deg  \n"
            f"**supervisor** {'running' if state == 'none' else 'STOP: ' + state} &nbsp; "
            f"**IK** {mode}  \n"
            f"**|tau_ext|** {tau:.2f} Nm &nbsp; "
            f"**obstacle** {true_obstacle_distance_m(s.robot):.3f} m  \n"
            f"**real-time factor** {s.real_time_factor():.3f} &nbsp; **overruns** {s.overruns}"
            + (" &nbsp; **PAUSED**" if self.paused else "")
            + (" &nbsp; **DROP**" if s.simulated_time_s < self.drop_until_s else "")
        )

    # the loop --------------------------------------------------------------------------------
    def _apply_requests(self) -> bool:
        """Apply what the page asked for; True if the session was restarted."""
        with self._lock:
            req, self._requests = self._requests, _Requests()
        s = self.session
        if req.reset:
            s.reset()
            self.obstacle_gizmo.position = tuple(s.obstacle0_m)
            install_weights(s, self.weights)
            s.controller.set_balance_weights(*self.lqr_weights)
            self.drop_until_s = -math.inf
            self.traces.clear()
        if req.weights is not None:
            install_weights(s, req.weights)  # refused values leave the stack as it was
            self.weights = req.weights
        if req.lqr is not None:
            self.apply_lqr_weights(*req.lqr)
        if req.drop:
            self.drop_until_s = s.simulated_time_s + self.config.lab.drop_duration_s
        if req.obstacle_m is not None:
            s.robot.set_obstacle_position(req.obstacle_m)
        force = np.array(self.push_force.value, dtype=float) if self.push_on.value else np.zeros(3)
        robot = s.robot
        point = (
            robot.spec.push_point_m if self.push_link.value == robot.spec.push_body else np.zeros(3)
        )
        robot.apply_force("lab_push", str(self.push_link.value), force, point)
        knock = self.config.lab.drop_force_n if s.simulated_time_s < self.drop_until_s else 0.0
        robot.apply_force(
            "lab_drop",
            PENDULUM_BODY,
            np.array([knock, 0.0, 0.0]),
            np.array([0.0, 0.0, robot.rod_length_m]),
        )
        return req.reset

    def apply_lqr_weights(self, q_diag: Sequence[float], q_u: float) -> bool:
        """Design the LQR from the page's weights; True if installed, else the refusal is shown
        and the running design stays."""
        try:
            self.session.controller.set_balance_weights(q_diag, q_u)
        except NullspaceBalanceError as exc:
            self.lqr_message = str(exc)
            installed = False
        else:
            self.lqr_weights = ([float(q) for q in q_diag], float(q_u))
            self.lqr_message = ""
            installed = True
        self.lqr_text.content = self._lqr_design_text()
        return installed

    def run(
        self,
        duration_s: float | None = None,
        stop: threading.Event | None = None,
        on_stop: Callable[[str], None] | None = None,
    ) -> LiveSummary:
        """Run until `duration_s` of simulated time (None: until Ctrl+C or `stop` is set)."""
        s = self.session
        if s.steps == 0:
            s.start_clock()  # the server's start-up is not the loop's time
        scene_period_s = 1.0 / self.config.lab.scene_rate_hz
        next_scene_s = next_status_s = time.perf_counter()
        interrupted_by = ""
        reported = False
        try:
            while (duration_s is None or s.simulated_time_s < duration_s) and not (
                stop is not None and stop.is_set()
            ):
                if self._apply_requests():
                    reported = False  # a new supervisor: its stop is reported again
                if self.paused:
                    time.sleep(0.02)
                    s.restart_schedule()
                else:
                    self.teach.elbow_m = s.truth.p_world_elbow_m
                    step = s.step()
                    if s.steps % TRACE_PERIOD_STEPS == 0:
                        self._trace()
                    if step.stopped and not reported:
                        reported = True
                        if on_stop is not None:
                            on_stop(step.stop_reason.value)
                now = time.perf_counter()
                if now >= next_scene_s:
                    next_scene_s = now + scene_period_s
                    self._update_scene()
                if now >= next_status_s:
                    next_status_s = now + 1.0 / STATUS_RATE_HZ
                    self._update_status()
                    self._update_plots()
                if not self.paused:
                    s.pace()
        except KeyboardInterrupt as exc:
            interrupted_by = getattr(exc, "signal_name", "SIGINT")
        return s.summary(interrupted_by)

    def close(self) -> None:
        """Stop the server."""
        with contextlib.suppress(Exception):
            self.server.stop()

    def __enter__(self) -> LabApp:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
