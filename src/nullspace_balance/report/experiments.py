"""The paper's experiments as `nullspace-balance report` reruns them (issue 14, item 1).

Each `Experiment` names what the paper claims (quoted verbatim from the paper's text, with its
section and figure), which run measures it on this implementation (a scenario of the catalogue, the
Cartesian identification of sec. 2.3, or the `compensation` study), the configuration overrides and
seed of the full and the `--quick` report, and the criterion that decides whether the claim holds:
a tuple of `Check`s on the run's own metrics (the scenarios' metrics, never re-implemented here).

Verdict (`verdict_of`): "holds" when every check passes, "does not hold" when none does, "partly"
otherwise; a run that failed is "error", one that did not run (Ctrl-C) "not run".
"""

from __future__ import annotations

import math
import operator
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from nullspace_balance.errors import ConfigError
from nullspace_balance.log import TimeSeries

Kind = Literal["scenario", "identification", "compensation"]
Op = Literal["<", "<=", ">", ">=", "=="]
Verdict = Literal["holds", "partly", "does not hold", "error", "not run"]

_OPS: Mapping[str, Callable[[Any, Any], bool]] = {
    "<": operator.lt,
    "<=": operator.le,
    ">": operator.gt,
    ">=": operator.ge,
    "==": operator.eq,
}


# --- the paper's words ---------------------------------------------------------------------------


def normalise_whitespace(text: str) -> str:
    """Runs of whitespace (line and page breaks of the paper's text) as one space."""
    return re.sub(r"\s+", " ", text).strip()


@dataclass(frozen=True)
class Quote:
    """A claim of the paper, verbatim: `fragments` are consecutive pieces of one passage (a figure
    caption or a page break may sit between them), each found in the paper's text up to
    whitespace; `where` is its section and figure."""

    where: str
    fragments: tuple[str, ...]

    @property
    def text(self) -> str:
        """The quote as shown: the fragments joined by an ellipsis."""
        return " [...] ".join(normalise_whitespace(f) for f in self.fragments)

    def missing_from(self, paper_text: str) -> list[str]:
        """The fragments not found in `paper_text` (empty: the quote is verbatim)."""
        paper = normalise_whitespace(paper_text)
        return [f for f in self.fragments if normalise_whitespace(f) not in paper]


# --- the criterion -------------------------------------------------------------------------------


def metric_value(metrics: Mapping[str, Any], path: str) -> Any:
    """The value at a dotted `path` of nested metrics (`qp.clipped_steps`); None when absent."""
    value: Any = metrics
    for part in path.split("."):
        if not isinstance(value, Mapping) or part not in value:
            return None
        value = value[part]
    return value


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        return None
    return float(value)


@dataclass(frozen=True)
class CheckOutcome:
    """One check on one run: the metric's value, the bound it was compared with, pass or fail
    (`note` says why a check could not be evaluated)."""

    check: Check
    value: Any
    bound: Any
    passed: bool
    note: str = ""


@dataclass(frozen=True)
class Check:
    """`metric op bound` on the run's metrics, with bound = `scale * reference + offset` when a
    `reference` metric is named, else `offset` (a number, or a bool for `==`). A missing or
    non-finite value fails the check."""

    metric: str
    op: Op
    offset: float | bool = 0.0
    reference: str | None = None
    scale: float = 1.0

    def describe(self) -> str:
        """The check as written next to the verdict, e.g. `tilt_rms <= 1.5 x baseline + 0.05`."""
        if self.reference is None:
            bound = (
                str(self.offset).lower() if isinstance(self.offset, bool) else f"{self.offset:g}"
            )
        else:
            bound = self.reference if self.scale == 1.0 else f"{self.scale:g} x {self.reference}"
            if self.offset:
                bound += f" + {self.offset:g}"
        return f"{self.metric} {self.op} {bound}"

    def evaluate(self, metrics: Mapping[str, Any]) -> CheckOutcome:
        """Compare the metric with its bound (see the class docstring)."""
        raw = metric_value(metrics, self.metric)
        if isinstance(self.offset, bool):
            if not isinstance(raw, bool):
                return CheckOutcome(self, raw, self.offset, False, "not a true/false metric")
            return CheckOutcome(self, raw, self.offset, _OPS[self.op](raw, self.offset))
        value = _number(raw)
        if value is None or not math.isfinite(value):
            return CheckOutcome(self, raw, None, False, f"{self.metric}: no finite value")
        bound = float(self.offset)
        if self.reference is not None:
            ref = _number(metric_value(metrics, self.reference))
            if ref is None or not math.isfinite(ref):
                return CheckOutcome(self, value, None, False, f"{self.reference}: no finite value")
            bound += self.scale * ref
        return CheckOutcome(self, value, bound, bool(_OPS[self.op](value, bound)))


def verdict_of(outcomes: Sequence[CheckOutcome]) -> Verdict:
    """ "holds": every check passed; "does not hold": none did; "partly": some did."""
    passed = sum(o.passed for o in outcomes)
    if outcomes and passed == len(outcomes):
        return "holds"
    return "partly" if passed else "does not hold"


# --- derived metrics (from a run's log, what the scenario does not compute) ----------------------


def tcp_offset_metrics(log: TimeSeries) -> dict[str, float]:
    """The TCP's horizontal deviation from r0 over the second half of a run (paper fig. 6): its
    largest norm there, the norm of its mean over the last quarter, and how far that mean moved from
    the third quarter's (a deviation that has stopped growing moves little)."""
    t = log["t_s"]
    dev = log["p_world_flange_m"][:, :2] - log["r0_xy_m"]
    t_end = float(t[-1])
    half = t > 0.5 * t_end
    third = half & (t <= 0.75 * t_end)
    last = t > 0.75 * t_end
    if not (np.any(third) and np.any(last)):
        return {}
    mean_third = dev[third].mean(axis=0)
    mean_last = dev[last].mean(axis=0)
    return {
        "tcp_deviation_second_half_max_m": float(np.max(np.linalg.norm(dev[half], axis=1))),
        "tcp_deviation_last_quarter_mean_m": float(np.linalg.norm(mean_last)),
        "tcp_deviation_growth_m": float(np.linalg.norm(mean_last - mean_third)),
    }


DERIVED: Mapping[str, Callable[[TimeSeries], dict[str, float]]] = {
    "tcp_offset": tcp_offset_metrics,
}


# --- the catalogue -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Setting:
    """How one report runs an experiment: overrides (`section.key=value`, on top of the scenario's
    defaults), seed and duration (None: the scenario's default)."""

    overrides: tuple[str, ...] = ()
    duration_s: float | None = None
    seed: int = 0


@dataclass(frozen=True)
class Experiment:
    """One experiment of the paper (see the module docstring). `scenario` is the catalogue
    scenario run (kind "scenario"), whose defaults apply to the other kinds too; `headline` the
    metrics of the summary table (label, dotted metric, unit); `shown` further metrics of its
    section; `derived` names a function of `DERIVED` applied to the run's log."""

    name: str
    title: str
    paper_ref: str
    claim_short: str
    quotes: tuple[Quote, ...]
    kind: Kind
    scenario: str
    full: Setting
    quick: Setting
    checks: tuple[Check, ...]
    headline: tuple[tuple[str, str, str], ...]
    shown: tuple[str, ...] = ()
    derived: str | None = None
    note: str = ""
    extra_defaults: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def setting(self, quick: bool) -> Setting:
        """The setting of the full or the quick report."""
        return self.quick if quick else self.full


_INTERACTION_CHECKS = (
    Check("fell", "==", False),
    Check("tilt_rms_deg_during_interaction", "<=", 0.05, "tilt_rms_deg_baseline", 1.5),
)
_QUICK_IDENTIFY = (
    "identify.frequencies_hz=[0.5, 1.0, 2.0, 3.0]",
    "identify.amplitudes_m=[0.01]",
    "identify.cycles=1",
)

EXPERIMENTS: tuple[Experiment, ...] = (
    Experiment(
        name="fig3_identification",
        title="Identified Cartesian dynamics and their compensation",
        paper_ref="sec. 2.3, eq. 5-7, fig. 3",
        claim_short=(
            "eq. 5 describes the arm's Cartesian lag; eq. 7 (omega_e = 1.23 omega_r) compensates it"
        ),
        quotes=(
            Quote(
                "sec. 2.3",
                (
                    "Starting from a point in the middle of the robot's workspace various circular "
                    "paths were commanded.",
                ),
            ),
            Quote(
                "sec. 2.3, fig. 3",
                (
                    "with proper chosen $\\omega_e = 1.23\\omega_r$ and $\\xi_e = \\xi_r$ was "
                    "sufficient. Figure 3 shows the phase plots of this compensation.",
                ),
            ),
        ),
        kind="identification",
        scenario="identify",
        full=Setting(),
        quick=Setting(overrides=_QUICK_IDENTIFY),
        checks=(
            Check("compensator_enabled", "==", True),
            Check("band_rms_residual", "<=", 0.15),
            Check("phase_lag_reduction_fraction_1hz", ">=", 0.4),
            Check("phase_lag_reduction_fraction_2hz", ">=", 0.4),
        ),
        headline=(
            ("omega_r", "omega_r_rad_s", "rad/s"),
            ("xi_r", "xi_r", ""),
            ("lag at 1 Hz without", "phase_lag_deg_1hz_without", "deg"),
            ("with eq. 7", "phase_lag_deg_1hz_with", "deg"),
            ("lag at 2 Hz without", "phase_lag_deg_2hz_without", "deg"),
            ("with eq. 7", "phase_lag_deg_2hz_with", "deg"),
        ),
        shown=("verdict", "band_phase_lag_deg", "omega_e_rad_s", "joint_bandwidth_hz"),
        note=(
            "Circles through the IK and the joint loop, rod locked, on the realistic plant "
            "(the Cartesian part of the identify command); the phase lags are measured with "
            "and without eq. 7."
        ),
        extra_defaults={"pendulum": {"locked": True}},
    ),
    Experiment(
        name="fig5_stabilize",
        title="Stabilization from 5 deg",
        paper_ref="sec. 4.2, fig. 5",
        claim_short="the controller balances the rod released at about 5 deg",
        quotes=(
            Quote(
                "sec. 4.2",
                (
                    "The inclination of the pendulum for the starting procedure was approximately "
                    "5 degrees.",
                ),
            ),
            Quote(
                "sec. 4.2, fig. 5",
                (
                    "Figure 5 shows the measurements of the inclination angles α and β . As one "
                    "can see, the designed controller was able to stabilize the inverted pendulum "
                    "in the upright position.",
                ),
            ),
        ),
        kind="scenario",
        scenario="stabilize",
        full=Setting(duration_s=10.0),
        quick=Setting(duration_s=10.0),
        checks=(
            Check("fell", "==", False),
            Check("settling_time_s", "<=", 2.0),
            Check("tilt_rms_deg_last_5s", "<=", 0.1),
        ),
        headline=(
            ("settling", "settling_time_s", "s"),
            ("tilt RMS, last 5 s", "tilt_rms_deg_last_5s", "deg"),
            ("TCP excursion", "tcp_max_excursion_m", "m"),
        ),
        shown=(
            "main_task_position_error_max_mm",
            "main_task_orientation_error_max_deg",
            "tcp_deviation_last_quarter_mean_m",
        ),
        derived="tcp_offset",
        note="Without a sensor offset the TCP returns to r0 (compare fig6_sensor_offset).",
    ),
    Experiment(
        name="fig6_sensor_offset",
        title="TCP deviation with a 0.5 deg inclination-sensor offset",
        paper_ref="sec. 4.2, fig. 6",
        claim_short="with sensor offsets the TCP deviation from r0 stays bounded but not zero",
        quotes=(
            Quote(
                "sec. 4.2, fig. 6",
                (
                    "In figure 6 the deviation of the position of the TCP from the "
                    "equilibrium-pose r_0 is shown when being projected onto an horizontal plane. "
                    "This deviation is kept bounded but is not brought to zero exactly because of "
                    "the offset-errors in the measurements",
                ),
            ),
        ),
        kind="scenario",
        scenario="stabilize",
        full=Setting(overrides=("sensors.tilt_offset_deg=0.5",), duration_s=20.0),
        quick=Setting(overrides=("sensors.tilt_offset_deg=0.5",), duration_s=12.0),
        checks=(
            Check("fell", "==", False),
            Check("tcp_deviation_second_half_max_m", "<=", 0.2),
            Check("tcp_deviation_last_quarter_mean_m", ">=", 0.005),
            Check("tcp_deviation_growth_m", "<=", 0.01),
        ),
        headline=(
            ("TCP offset from r0", "tcp_deviation_last_quarter_mean_m", "m"),
            ("still moving by", "tcp_deviation_growth_m", "m"),
            ("tilt RMS", "tilt_rms_deg_last_5s", "deg"),
        ),
        shown=("tcp_deviation_second_half_max_m", "tcp_max_excursion_m"),
        derived="tcp_offset",
        note=(
            "Deviation metrics from the run's log over its second half: largest norm, the norm of "
            "the mean over the last quarter, and how far that mean moved from the third quarter's."
        ),
    ),
    Experiment(
        name="sec42_equilibrium",
        title="The TCP follows steps of the equilibrium r0",
        paper_ref="sec. 4.2",
        claim_short="when r0 changes, the end-effector follows while balancing",
        quotes=(
            Quote(
                "sec. 4.2",
                (
                    "When the given equilibrium-position was changed, the end-effector followed "
                    "according to these changes while stabilizing the pendulum.",
                ),
            ),
        ),
        kind="scenario",
        scenario="equilibrium",
        full=Setting(duration_s=10.0),
        quick=Setting(duration_s=10.0),
        checks=(
            Check("fell", "==", False),
            Check("final_tcp_error_from_r0_m", "<=", 0.02),
        ),
        headline=(
            ("final TCP error from the new r0", "final_tcp_error_from_r0_m", "m"),
            ("tilt RMS, last 5 s", "tilt_rms_deg_last_5s", "deg"),
        ),
        shown=("tcp_max_excursion_m", "settling_time_s"),
        note="r0 steps 0.1 m in x at 4 s and 0.1 m in y at 7 s.",
    ),
    Experiment(
        name="fig7_command",
        title="Nullspace motion commanded by a teach device",
        paper_ref="sec. 3.2, 4.3, fig. 7",
        claim_short="a teach device moves the elbow without affecting the balancing",
        quotes=(
            Quote(
                "sec. 3.2",
                (
                    "the movements of a reference frame, which is fixed to a particular joint, can "
                    "be commanded by a 6 DOF teach device in this way without affecting the "
                    "trajectory of the end-effector.",
                ),
            ),
            Quote(
                "sec. 4.3, fig. 7",
                (
                    "All these subtasks were performed without",
                    "affecting the stabilization task. Figure 7 shows an online commanded (as "
                    "described in section 3.2) nullspace-motion.",
                ),
            ),
        ),
        kind="scenario",
        scenario="command",
        full=Setting(),
        quick=Setting(),
        checks=(
            *_INTERACTION_CHECKS,
            Check("elbow_displacement_max_m", ">=", 0.10),
            Check(
                "main_task_position_error_max_mm",
                "<=",
                1.0,
                "baseline_main_task_position_error_max_mm",
            ),
            Check(
                "main_task_orientation_error_max_deg",
                "<=",
                0.2,
                "baseline_main_task_orientation_error_max_deg",
            ),
        ),
        headline=(
            ("elbow moved", "elbow_displacement_max_m", "m"),
            ("tilt RMS", "tilt_rms_deg_during_interaction", "deg"),
            ("without the device", "tilt_rms_deg_baseline", "deg"),
        ),
        shown=("nullspace_joint_motion_rad", "ee_height_drift_m"),
        note="The same seed runs twice: with the teach device and without (the baseline).",
    ),
    Experiment(
        name="fig8_touch",
        title="Nullspace motion by touch (joint torque sensors)",
        paper_ref="sec. 3.3, 4.3, fig. 8",
        claim_short=(
            "a push on the arm, sensed by the torque sensors, makes it yield while balancing"
        ),
        quotes=(
            Quote(
                "sec. 3.3",
                (
                    "Using the robots joint torque sensors the nullspace motion can be used for "
                    "reactions due to external forces.",
                ),
            ),
            Quote(
                "sec. 4.3, fig. 8",
                (
                    "In the case of null motion by touch (figure 8), the external torques are "
                    "applied by the user.",
                ),
            ),
        ),
        kind="scenario",
        scenario="touch",
        full=Setting(),
        quick=Setting(),
        checks=(
            *_INTERACTION_CHECKS,
            Check("yield_direction_cos", ">=", 0.7),
            Check("elbow_yield_during_push_m", ">=", 0.05),
        ),
        headline=(
            ("yield direction cos", "yield_direction_cos", ""),
            ("elbow yield", "elbow_yield_during_push_m", "m"),
            ("tilt RMS", "tilt_rms_deg_during_interaction", "deg"),
            ("without the push", "tilt_rms_deg_baseline", "deg"),
        ),
        shown=("push_force_n", "tau_ext_error_rms_nm", "tau_ext_rest_max_nm"),
        note="A 20 N push on the elbow link for 2 s, a physical force in MuJoCo.",
    ),
    Experiment(
        name="fig9_avoid",
        title="Collision avoidance with nullspace motion",
        paper_ref="sec. 3.4, 4.3, fig. 9",
        claim_short="the elbow moves away from a tracked object inside d0 while balancing",
        quotes=(
            Quote(
                "sec. 3.4",
                (
                    "If this distance is smaller than a proper chosen value d_0 , then the robot "
                    "should move away according to the potential field $V(d)$.",
                ),
            ),
            Quote(
                "sec. 4.3, fig. 9",
                (
                    "Also the collision avoidance is here only presented for pure nullspace "
                    "movements.",
                ),
            ),
        ),
        kind="scenario",
        scenario="avoid",
        full=Setting(),
        quick=Setting(duration_s=8.0),
        checks=(
            *_INTERACTION_CHECKS,
            Check("min_obstacle_distance_without_subtask_m", "<=", 0.0),
            Check("min_obstacle_distance_m", ">=", 0.0, "influence_distance_m", 0.8),
        ),
        headline=(
            ("closest approach", "min_obstacle_distance_m", "m"),
            ("without the subtask", "min_obstacle_distance_without_subtask_m", "m"),
            ("d0", "influence_distance_m", "m"),
        ),
        shown=("tilt_rms_deg_during_interaction", "tilt_rms_deg_baseline"),
        note=(
            "A 5 cm sphere moves into the elbow's path; the baseline runs without the avoidance "
            "subtask (a negative distance: the sphere cuts into the arm)."
        ),
    ),
    Experiment(
        name="compensation_study",
        title="How slow a robot eq. 7 lets balance",
        paper_ref="sec. 2.3, eq. 7",
        claim_short="considering the Cartesian dynamics (eq. 7) is needed on a lagging robot",
        quotes=(
            Quote(
                "sec. 2",
                (
                    "For the realization with the DLR’s light-weight robot it was also necessary "
                    "to consider the robot’s cartesian dynamics by a proper excitation of the "
                    "joint controllers.",
                ),
            ),
            Quote(
                "sec. 2.3",
                (
                    "An ideal compensation of this dynamics would require an inversion of the "
                    "function $G_{simpler}(s)$. It is obvious that this could not be implemented "
                    "in a causal matter. Instead a compensation of the form",
                    "was sufficient.",
                ),
            ),
        ),
        kind="compensation",
        scenario="compensation",
        full=Setting(),
        quick=Setting(
            overrides=(*_QUICK_IDENTIFY, "compensation.study_bandwidths_hz=[8.0, 3.0]"),
            duration_s=6.0,
        ),
        checks=(
            Check(
                "lowest_settling_bandwidth_hz_with_compensation",
                "<",
                0.0,
                "lowest_settling_bandwidth_hz_without_compensation",
            ),
            Check("phase_lag_reduction_fraction_1hz", ">=", 0.4),
        ),
        headline=(
            (
                "lowest bandwidth, without eq. 7",
                "lowest_settling_bandwidth_hz_without_compensation",
                "Hz",
            ),
            ("with eq. 7", "lowest_settling_bandwidth_hz_with_compensation", "Hz"),
        ),
        shown=(
            "bandwidth_reduction_fraction",
            "phase_lag_reference_bandwidth_hz",
            "phase_lag_deg_1hz_without",
            "phase_lag_deg_1hz_with",
            "phase_lag_deg_2hz_without",
            "phase_lag_deg_2hz_with",
            "settling_limit_s",
        ),
        note=(
            "Each joint bandwidth is identified and balanced without and with the identified eq. 7 "
            "(balanced: never fell, settled within the limit); every bandwidth is a task of the "
            "run executor. The phase lags are those at the lowest bandwidth that balances without."
        ),
    ),
    Experiment(
        name="baseline_eq11",
        title="Constrained least squares vs the pseudo-inverse (eq. 11) at a joint limit",
        paper_ref="sec. 3, eq. 11 vs eq. 14-20",
        claim_short="the QP enforces joint limits as inequalities; eq. 11 cannot",
        quotes=(
            Quote(
                "sec. 3",
                (
                    "The major advantage on utilizing some constraint optimization approach is, "
                    "that physical constraints, like joint speed limits can be enforced in a "
                    "natural and pretty easy way via inequality constraints.",
                ),
            ),
        ),
        kind="scenario",
        scenario="baseline",
        full=Setting(),
        quick=Setting(duration_s=3.0),
        checks=(
            Check("qp.fell", "==", False),
            Check("qp.clipped_steps", "==", 0.0),
            Check("qp.steps_beyond_hard_limit", "==", 0.0),
            Check("qp.ik_main_task_residual_max", "<=", 1e-9),
            Check("pseudoinverse.clipped_steps", ">=", 1.0),
            Check(
                "pseudoinverse.main_task_position_error_max_mm",
                ">=",
                0.0,
                "qp.main_task_position_error_max_mm",
                2.0,
            ),
        ),
        headline=(
            ("QP fell", "qp.fell", ""),
            ("eq. 11 fell", "pseudoinverse.fell", ""),
            ("eq. 11 clipped steps", "pseudoinverse.clipped_steps", ""),
            ("flange xy error max QP", "qp.main_task_position_error_max_mm", "mm"),
            ("eq. 11", "pseudoinverse.main_task_position_error_max_mm", "mm"),
        ),
        shown=(
            "qp.commanded_steps_at_soft_limit",
            "pseudoinverse.clipped_steps_at_joint_limit",
            "pseudoinverse.ik_main_task_residual_max",
            "pseudoinverse.fell_at_s",
            "qp.flange_height_drift_max_m",
            "pseudoinverse.flange_height_drift_max_m",
            "pseudoinverse_without_turn.fell",
        ),
        note=(
            "12 deg start, the elbow turned toward joint 3's limit by the teach device; the same "
            "seed with ik.method = qp and = pseudoinverse (clipped to eq. 18 after the solve)."
        ),
    ),
)


def experiments() -> Mapping[str, Experiment]:
    """Every experiment of the report by name, in the report's order."""
    return {e.name: e for e in EXPERIMENTS}


def get_experiment(name: str) -> Experiment:
    """The experiment called `name` (ConfigError listing the names otherwise)."""
    table = experiments()
    if name not in table:
        raise ConfigError(f"unknown experiment '{name}'; accepted: {', '.join(table)}")
    return table[name]
