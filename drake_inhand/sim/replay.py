"""Replays a log through the estimator's diagram: LogReplaySource -> InHandPoseEstimator.

The same estimator, configured by the same scenario, as in the simulation; the log replaces
the simulated hand. A log is checked against the model before anything runs (joints,
torques, velocities, bad samples, its sample rate) and what could not be used is said, with
counts. Samples with a NaN or infinite model-joint value are dropped, so that each estimator
tick takes the newest good sample before it; a long gap between samples is shortened in the
replay's time base (:func:`replay_timeline`), so that a log with a year between two samples
replays in seconds, and ``ReplayResult.log_times`` maps the estimates back to the log's clock.
"""

from __future__ import annotations

import copy
import dataclasses as dc
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder

from drake_inhand.logs.joint_log import JointLog
from drake_inhand.logs.joint_map import JointMap, map_to_model
from drake_inhand.model.setup import EstimationSetup
from drake_inhand.sim.replay_timeline import ReplayTimeline, replay_timeline
from drake_inhand.sim.scenario import Scenario, estimation_setup, scenario_names
from drake_inhand.sim.simulate import EstimateLog, NoEstimateError, run_diagram, scenario_camera
from drake_inhand.sim.simulation import add_estimator
from drake_inhand.systems.estimate_visualizer import add_estimate_visualizer
from drake_inhand.systems.estimator import joint_input_order
from drake_inhand.systems.replay_source import LogReplaySource
from drake_inhand.systems.replay_view import add_replay_view
from drake_inhand.systems.sensors import STAMP_TOLERANCE
from drake_inhand.systems.visualize import Camera


@dc.dataclass
class PreparedLog:
    """A log in model joint order, ready for the source, and what replay can do with it.

    ``log`` holds only the samples the estimator can use: those with a NaN or infinite
    model-joint value are dropped (``dropped_samples`` of them; ``sample_indices`` (N,) maps
    each kept sample to its index in the log given to :func:`prepare_log`).
    """

    log: JointLog
    # False when the log has no velocities: the motion model then uses Δq alone.
    has_velocity: bool
    warnings: list[str]
    dropped_samples: int = 0
    sample_indices: np.ndarray | None = None
    # The replay's clock at the period it was prepared for; None: not yet known (run_replay
    # makes it at the setup's period).
    timeline: ReplayTimeline | None = None


def prepare_log(log: JointLog, model_joints: list[str], joint_map: JointMap | None = None,
                where: str = "joint map", *, input_joints: list[str] | None = None,
                period: float | None = None) -> PreparedLog:
    """Maps the joints and checks what the estimator needs; the prepared log's columns are
    in ``model_joints`` order (the estimator's model order, e.g. ``measured_joint_names``).

    ``input_joints`` are the joints a log without names (indexed columns, LCM) holds, in
    column order: a setup's ``joint_names``, the order its hand driver reports; None or
    empty: ``model_joints``. Named columns map by name (and ``joint_map``) whatever it is.

    Samples with a NaN or infinite model-joint value (a message with an empty effort array,
    a damaged reading) are dropped, counted in a warning, so that the source holds the
    newest good sample at each estimator tick. With the estimator's ``period`` (s), the
    replay's clock is made here (:func:`replay_timeline`: long gaps, a sample rate too low
    for the period, very irregular stamps, each a warning); without it, ``run_replay``
    makes it at its setup's period.

    Raises ValueError when the log cannot drive the estimator (a model joint missing, no
    torques at all, no sample with finite values); the message carries every warning found
    before, so that one run tells everything wrong with a log. SetupError when
    ``input_joints`` are not the model's joints.
    """
    input_joints = list(input_joints or model_joints)
    to_model = joint_input_order(input_joints, model_joints)
    try:
        mapped = map_to_model(log, input_joints, joint_map, where)
    except ValueError as error:
        raise ValueError(_with_warnings(str(error), log.warnings)) from error
    if to_model is not None:
        def pick(array):
            return None if array is None else array[:, to_model]
        mapped = dc.replace(mapped, joint_names=list(model_joints), q=pick(mapped.q),
                            v=pick(mapped.v), tau=pick(mapped.tau))
    warnings = list(mapped.warnings)
    if mapped.tau is None:
        raise ValueError(_with_warnings(
            f"{log.source}: the log has no joint torques; the estimator detects contacts and "
            f"estimates forces and pose from them, so it cannot run on joint positions alone",
            warnings))
    has_velocity = mapped.v is not None
    if not has_velocity:
        mapped = dc.replace(mapped, v=np.zeros_like(mapped.q), warnings=warnings)
        warnings.append(f"{log.source}: without velocities the motion model uses the change "
                        f"of q alone and joint damping is not compensated")
    bad = ~(np.isfinite(mapped.q).all(axis=1) & np.isfinite(mapped.v).all(axis=1)
            & np.isfinite(mapped.tau).all(axis=1))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        fields = [name for name in ("q", "v", "tau")
                  if not np.isfinite(getattr(mapped, name)[k]).all()]
        found = (f"{int(bad.sum())} of {len(bad)} samples have NaN or infinite model-joint "
                 f"values (first: sample {k}, in {', '.join(fields)})")
        if bad.all():
            raise ValueError(_with_warnings(
                f"{log.source}: no sample has finite values for every model joint: {found}",
                warnings))
        warnings.append(f"{log.source}: {found}; they are dropped: each estimator tick takes "
                        f"the newest sample before it that has none")
    kept = np.flatnonzero(~bad)
    if bad.any():
        mapped = mapped.rows(~bad)
    prepared = PreparedLog(mapped, has_velocity, warnings, int(bad.sum()), kept)
    return prepared if period is None else with_timeline(prepared, period)


def with_timeline(prepared: PreparedLog, period: float) -> PreparedLog:
    """``prepared`` with its replay clock at the estimator's ``period`` (s): the timeline of
    :func:`replay_timeline`, whose warnings replace those of an earlier timeline."""
    if prepared.timeline is not None and prepared.timeline.period == period:
        return prepared
    timeline = replay_timeline(prepared.log, period, prepared.sample_indices)
    earlier = prepared.timeline.warnings if prepared.timeline is not None else []
    warnings = [w for w in prepared.warnings if w not in earlier] + timeline.warnings
    return dc.replace(prepared, warnings=warnings, timeline=timeline)


def replay_scenario_name(log: JointLog, given: str | None) -> tuple[str, JointLog]:
    """The scenario a replay of ``log`` runs with, and the log with what to say about it.

    ``given`` (``--scenario``: a name or a YAML file) wins, with a warning in the returned
    log's warnings when the log names another scenario; without it, the scenario the log
    names, which must be a built-in one (``scenario_names()``): a log's ``scenario`` string
    is data from the file and never a path to load. "" when neither names one.

    Raises ValueError naming the log when the scenario it names is not a built-in one.
    """
    named = log.scenario or ""
    if given:
        path = Path(given)
        chosen = path.stem if path.suffix in (".yaml", ".yml") else given
        if named and named != chosen:
            warning = (f"{log.source}: the log was recorded with scenario {_shown(named)}; "
                       f"replaying it with {_shown(given)} (--scenario), whose hand, object "
                       f"or estimator may differ")
            log = dc.replace(log, warnings=[*log.warnings, warning])
        return given, log
    if named and named not in scenario_names():
        raise ValueError(
            f"{log.source}: the log names scenario {_shown(named)}, which is not a built-in "
            f"scenario ({', '.join(scenario_names())}); a log does not choose a scenario "
            f"file: pass --scenario NAME_OR_FILE or --setup FILE explicitly")
    return named, log


def _shown(text: str, limit: int = 80) -> str:
    """``text`` quoted on one line for a message, cut to ``limit`` characters."""
    quoted = repr(text[:limit])  # cut first: the string may be a file's worth
    return quoted if len(quoted) <= limit else quoted[:limit - 4] + "...'"


def _with_warnings(message: str, warnings: list[str]) -> str:
    """One line: the error, then what else was found in the log (so that one run tells
    everything wrong with it)."""
    if not warnings:
        return message
    return f"{message} (also found: {'; '.join(warnings)})"


@dc.dataclass
class ReplayDiagram:
    diagram: object
    source: LogReplaySource
    estimator: object
    loggers: dict
    visualizer: object = None


def replay_setup(source: Scenario | EstimationSetup, prepared: PreparedLog
                 ) -> tuple[EstimationSetup, RigidTransform, Camera]:
    """The setup a replay of ``prepared`` runs with, its initial estimate and its camera: a
    setup as given, or the one a scenario carries. The log's own initial estimate, where it
    has one, replaces the setup's (a scenario's is its object's pose as given, to the bit,
    not through the setup's roll-pitch-yaw); so does the log's torque kind where it states one (a
    native log's recorded kind, or the one its opener was told), and without velocities
    σ_v is infinite."""
    if isinstance(source, Scenario):
        setup, camera = estimation_setup(source), scenario_camera(source)
    else:
        setup, camera = copy.deepcopy(source), Camera()
    if prepared.log.X_PO_init is not None:
        X_PO_init = RigidTransform(prepared.log.X_PO_init)
    elif isinstance(source, Scenario):
        X_PO_init = source.object.X_PO.GetDeterministicValue()
    else:
        X_PO_init = setup.X_PO_init
    if prepared.log.torque_kind is not None:
        setup.sensing.torque_kind = prepared.log.torque_kind
    setup.joint_names = []  # the prepared log is in model joint order
    if not prepared.has_velocity:
        setup.sensing.sigma_v = np.inf
    return setup, X_PO_init, camera


def build_replay(setup: EstimationSetup, prepared: PreparedLog, meshcat=None,
                 X_WP: RigidTransform | None = None,
                 X_PO_init: RigidTransform | None = None) -> ReplayDiagram:
    """LogReplaySource -> the estimator of ``setup`` (from ``replay_setup``), and Meshcat's
    views of the logged hand, the truth if logged, and the estimate if ``meshcat`` is given.
    The source replays ``prepared``'s timeline (made at the setup's period if it has none)."""
    log = prepared.log
    timeline = with_timeline(prepared, setup.estimator.period).timeline
    builder = DiagramBuilder()
    source = builder.AddNamedSystem("log_replay", LogReplaySource(
        timeline.t, log.q, log.v, log.tau, log.X_PO_true))
    estimator, loggers = add_estimator(
        builder, setup,
        [source.GetOutputPort(name) for name in ("q", "v", "tau", "sample_time")],
        X_PO_init=X_PO_init)
    visualizer = None
    if meshcat is not None:
        truth = source.GetOutputPort("X_PO_true") if source.HasOutputPort("X_PO_true") else None
        visualizer = add_replay_view(builder, setup, source.GetOutputPort("q"), truth,
                                     meshcat, X_WP)
        add_estimate_visualizer(builder, estimator, meshcat, X_WP, truth)
    diagram = builder.Build()
    diagram.set_name("drake_inhand_replay")
    return ReplayDiagram(diagram, source, estimator, loggers, visualizer)


@dc.dataclass
class ReplayResult:
    scenario_name: str
    # With its timeline at the period the replay ran at.
    prepared: PreparedLog
    estimate: EstimateLog
    wall_time_s: float
    # The replay timeline's t (JointLog.t's origin) of the replay's time 0, the first sample.
    start_time: float
    link_names: list[str] = dc.field(default_factory=list)
    symmetry_axis_O: list | None = None
    html_path: Path | None = None

    @property
    def duration_s(self) -> float:
        """The log's span (s), first sample to last, on its own clock."""
        return float(self.prepared.log.t[-1] - self.prepared.log.t[0])

    @property
    def replayed_s(self) -> float:
        """The replay's span (s): the log's, less the time skipped in its long gaps."""
        t = self._timeline.t
        return float(t[-1] - t[0])

    @property
    def realtime_factor(self) -> float:
        """Replayed seconds per second of wall time."""
        return self.replayed_s / self.wall_time_s

    @property
    def log_times(self) -> np.ndarray:
        """The estimates' sample stamps on the log's clock (s), across skipped gaps too."""
        timeline = self._timeline
        # The sample each estimate stepped on: its stamp is that sample's on the source's
        # clock (timeline.t - start_time, computed as the source does).
        samples = np.searchsorted(timeline.t - self.start_time, self.estimate.t, side="right")
        samples = np.clip(samples - 1, 0, len(timeline.t) - 1)
        log = self.prepared.log
        return np.where(timeline.skipped[samples] == 0.0, self.estimate.t + self.start_time,
                        log.t[samples]) + log.time_offset

    @property
    def _timeline(self) -> ReplayTimeline:
        if self.prepared.timeline is None:
            raise ValueError("ReplayResult: the prepared log has no timeline; run_replay "
                             "makes one")
        return self.prepared.timeline

    def summary(self) -> dict:
        log = self.prepared.log
        # Truth on the replay's clock, as the estimates are.
        on_replay_clock = dc.replace(log, t=self._timeline.t)
        return {
            "scenario": self.scenario_name,
            "log": log.source,
            "samples": log.num_samples,
            "samples_dropped": self.prepared.dropped_samples,
            "time_span_s": list(log.time_span),
            "duration_s": self.duration_s,
            "gaps_skipped_s": float(self._timeline.skipped[-1]),
            "realtime_factor": self.realtime_factor,
            "warnings": list(self.prepared.warnings),
            "estimator": self.estimate.summary(on_replay_clock, self.symmetry_axis_O,
                                               self.start_time),
        }


def run_replay(name: str, source: Scenario | EstimationSetup, prepared: PreparedLog, *,
               meshcat=None, html: Path | None = None, realtime_rate: float = 0.0,
               progress: bool = True) -> ReplayResult:
    """Runs the replay diagram over the whole log and collects the estimates; ``source`` is
    an estimation setup, or a scenario, which carries one. The replay runs on ``prepared``'s
    timeline at the setup's period (made or remade here if it was prepared for another).

    Raises ValueError naming the log when the estimator took no step: no tick had a usable
    sample (every one it stepped on rejected).
    """
    setup, X_PO_init, camera = replay_setup(source, prepared)
    period = setup.estimator.period
    prepared = with_timeline(prepared, period)
    replay = build_replay(setup, prepared, meshcat, camera.X_WP, X_PO_init)
    duration = replay.source.duration
    # Just past the estimator's first tick at or after the last sample, which takes it.
    end = period * np.ceil((duration - STAMP_TOLERANCE) / period) + STAMP_TOLERANCE
    simulator, wall_time, html_path = run_diagram(
        replay.diagram, camera, end, duration, name, meshcat=meshcat,
        visualizer=replay.visualizer, html=html, realtime_rate=realtime_rate,
        progress=progress, unit="log s")
    try:
        estimate = EstimateLog.from_loggers(replay.loggers, simulator.get_context(),
                                            replay.estimator)
    except NoEstimateError as error:
        raise ValueError(f"{prepared.log.source}: {error} over its {prepared.log.num_samples} "
                         f"samples") from error
    return ReplayResult(name, prepared, estimate, wall_time, replay.source.start_time,
                        replay.estimator.link_names, setup.symmetry_axis_O or None,
                        html_path)
