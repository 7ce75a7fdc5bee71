"""Runs the simulated diagram: progress bar, real-time factor, recording, log and summary."""

from __future__ import annotations

import dataclasses as dc
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from tqdm import tqdm

from drake_inhand.estimation import metrics
from drake_inhand.logs.native import NativeLog
from drake_inhand.sim.scenario import MAX_DURATION, Scenario, check_run_size
from drake_inhand.sim.simulation import build_simulation
from drake_inhand.systems.estimator import DIAGNOSTICS
from drake_inhand.systems.sensors import STAMP_TOLERANCE
from drake_inhand.systems.visualize import Camera, frame_camera, write_recording

# Sim time (s) advanced between progress-bar updates.
PROGRESS_CHUNK_S = 0.05


@dc.dataclass
class SimulationResult:
    scenario_name: str
    seed: int
    duration_s: float
    wall_time_s: float
    log: NativeLog
    # Start (s) of the manipulation, for the rotation range (0: the whole run).
    manipulation_start: float = 0.0
    html_path: Path | None = None
    # The estimator's trajectory (EstimateLog) when it ran in the loop.
    estimate: object = None
    symmetry_axis_O: list | None = None
    estimator_period_s: float | None = None

    @property
    def realtime_factor(self) -> float:
        return self.duration_s / self.wall_time_s

    def summary(self) -> dict:
        log = self.log
        return {
            "scenario": self.scenario_name,
            "seed": self.seed,
            "duration_s": self.duration_s,
            "realtime_factor": self.realtime_factor,
            "estimator_period_s": self.estimator_period_s,
            "object_held": metrics.object_held(log.t, log.X_PO_true, log.in_contact),
            "truth": metrics.true_motion(log.t, log.X_PO_true, self.manipulation_start),
        } | ({"estimator": self.estimate.summary(log, self.symmetry_axis_O)}
             if self.estimate is not None else {})


def run_simulation(name: str, scenario: Scenario, *, seed: int = 0, duration: float | None = None,
                   meshcat=None, html: Path | None = None, realtime_rate: float = 0.0,
                   progress: bool = True, where: str = "scenario") -> SimulationResult:
    """Simulates ``scenario`` for ``duration`` (default: the scenario's) and collects the log.

    A Meshcat recording is made when ``html`` is given (``meshcat`` is then required).
    """
    duration = scenario.duration if duration is None else duration
    if not 0 < duration <= MAX_DURATION:
        raise ValueError(f"duration must be positive and at most {MAX_DURATION:g} s, got "
                         f"{duration} s")
    check_run_size(scenario.sensor.rate_hz, duration, where)
    sim = build_simulation(scenario, seed=seed, meshcat=meshcat, where=where)
    # Just past the end: the updates due at `duration` run, so the estimator takes the last
    # sample (stamped `duration`) as a replay of the log does.
    simulator, wall_time, html_path = run_diagram(
        sim.diagram, scenario_camera(scenario), duration + STAMP_TOLERANCE, duration, name,
        meshcat=meshcat,
        visualizer=sim.visualizer, html=html, realtime_rate=realtime_rate, progress=progress)
    context = simulator.get_context()
    estimate = None
    if sim.estimator is not None:
        estimate = EstimateLog.from_loggers(sim.estimator_loggers, context, sim.estimator)
    return SimulationResult(name, seed, duration, wall_time,
                            collect_log(sim, context, name, seed),
                            manipulation_start(scenario), html_path, estimate,
                            scenario.object.symmetry_axis_O or None,
                            scenario.estimator.period if estimate is not None else None)


def scenario_camera(scenario: Scenario) -> Camera:
    """The scenario's Meshcat camera: the palm's pose in W, the camera's place and target."""
    return Camera(scenario.hand.X_WP.GetDeterministicValue(), scenario.camera.position_P,
                  scenario.camera.target_P)


def run_diagram(diagram, camera: Camera, end: float, shown: float, name: str, *,
                meshcat=None, visualizer=None, html: Path | None = None,
                realtime_rate: float = 0.0, progress: bool = True, unit: str = "sim s"):
    """Runs ``diagram`` to ``end`` (s) in chunks, the progress bar over ``shown`` seconds,
    with ``camera`` on ``meshcat`` and a recording to ``html`` if given.

    Returns (simulator, wall time of the run in s, the recording's path or None).
    """
    if meshcat is not None:
        frame_camera(meshcat, camera)
        if html is not None:
            visualizer.StartRecording()
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(realtime_rate)
    simulator.Initialize()
    bar = progress_bar(shown, name, progress, unit)
    wall_start = time.perf_counter()
    for k in range(1, int(np.ceil(end / PROGRESS_CHUNK_S)) + 1):
        simulator.AdvanceTo(min(k * PROGRESS_CHUNK_S, end))
        if bar is not None:
            bar.update(min(simulator.get_context().get_time(), shown) - bar.n)
    wall_time = time.perf_counter() - wall_start
    if bar is not None:
        bar.close()
    html_path = write_recording(meshcat, visualizer, html) if html is not None else None
    return simulator, wall_time, html_path


def manipulation_start(scenario: Scenario) -> float:
    """Time of the waypoint before the first 'manipulate' one; 0 if there is none."""
    waypoints = scenario.grasp.waypoints
    for before, waypoint in zip(waypoints[:-1], waypoints[1:], strict=True):
        if waypoint.phase == "manipulate":
            return before.time
    return 0.0


class NoEstimateError(ValueError):
    """The estimator took no step in a run: no tick had a usable sample."""


@dc.dataclass
class EstimateLog:
    """The estimator's outputs at each of its steps (rows before the first step dropped)."""

    t: np.ndarray  # (N,) time of the measurement each estimate used
    X_PO: np.ndarray  # (N, 4, 4)
    P_pose: np.ndarray  # (N, 6, 6)
    in_contact: np.ndarray  # (N, L) bool
    forces: np.ndarray  # (N, L) normal force (N) of each link's contact, 0 without one
    force_sigmas: np.ndarray  # (N, L) its 1σ (N)
    diagnostics: dict  # name -> (N,)
    link_is_felt: list
    link_names: list
    # Why the last rejected sample was rejected ("" when none was).
    last_rejection: str = ""

    @classmethod
    def from_loggers(cls, loggers, context, estimator) -> EstimateLog:
        """The logged outputs, and the estimator's outputs at the end (``context``, the root
        context): a logger publishes before the updates due at its time, so the last step's
        estimate is in no log.

        Raises NoEstimateError (a ValueError) when the estimator took no step: every sample
        its ticks saw was rejected (NaN, infinite or implausible), so there is no estimate.
        """
        estimator_context = estimator.GetMyContextFromRoot(context)
        data = {key: np.vstack([logger.FindLog(context).data().T,
                                estimator.GetOutputPort(key).Eval(estimator_context)])
                for key, logger in loggers.items()}
        diagnostics = {name: data["diagnostics_vector"][:, i]
                       for i, name in enumerate(DIAGNOSTICS)}
        keep = np.flatnonzero(np.isfinite(diagnostics["time"]))
        last_rejection = estimator.filter_state(estimator_context).last_rejection
        if len(keep) == 0:
            rejected = int(diagnostics["rejected_samples"][-1])
            raise NoEstimateError(
                f"the estimator took no step: no tick of its period had a usable sample "
                f"({rejected} rejected as NaN, infinite or implausible; the last: "
                f"{last_rejection or 'none'}), so there is no estimate")
        # One row per filter step, its last: the logger publishes at its own period, and
        # samples rejected after the step are counted only in later rows of the same step.
        times = diagnostics["time"][keep]
        rows = keep[np.r_[times[1:] != times[:-1], True]]
        return cls(t=diagnostics["time"][rows],
                   X_PO=data["X_PO_matrix"][rows].reshape(-1, 4, 4),
                   P_pose=data["pose_covariance"][rows].reshape(-1, 6, 6),
                   in_contact=data["in_contact"][rows] > 0.5,
                   forces=data["contact_forces"][rows],
                   force_sigmas=data["contact_force_sigmas"][rows],
                   diagnostics={k: v[rows] for k, v in diagnostics.items()}
                   | {"step_time_s": estimator.step_timer.at(diagnostics["time"][rows])},
                   link_is_felt=list(estimator.link_is_felt),
                   link_names=list(estimator.link_names), last_rejection=last_rejection)

    def summary(self, log, symmetry_axis_O, start_time: float = 0.0) -> dict:
        """The estimator keys of a run's summary against ``log`` (a NativeLog or JointLog);
        its truth, where it has any, is on the log's clock, which starts at ``start_time``."""
        last = {k: int(v[-1]) for k, v in self.diagnostics.items()
                if k in ("rejected_samples", "rejected_updates", "replaced_readings",
                         "contacts_added", "contacts_removed")}
        return metrics.estimator_metrics(
            self.t, self.X_PO, self.P_pose, self.in_contact, self.diagnostics["step_time_s"],
            last, truth_t=log.t - start_time, X_PO_true=log.X_PO_true,
            in_contact_true=log.in_contact, X_PO_init=log.X_PO_init, axis_O=symmetry_axis_O,
            scored_links=np.array(self.link_is_felt), link_names=self.link_names) | {
                "last_rejected_sample": self.last_rejection}


def progress_bar(duration: float, name: str, enabled: bool, unit: str = "sim s"):
    """A tqdm bar over ``duration`` seconds of simulated (or replayed) time; None if off."""
    if not enabled:
        return None
    return tqdm(total=duration, unit=unit, desc=name,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} " + unit
                           + " [{elapsed}<{remaining}]")


def collect_log(sim, root_context, name: str, seed: int) -> NativeLog:
    """The native log of a finished run: measurements and truth at the sensor's instants."""
    data = {key: logger.FindLog(root_context) for key, logger in sim.loggers.items()}
    # The sensor's own stamps (sample k at k/rate), not the logger's publish times, which
    # differ from them by round-off: the estimator steps on the stamps. A dropped sample
    # (sensor faults) leaves its predecessor on show: one row per delivered sample.
    stamps = data["sample_time"].data()[0]
    rows = np.flatnonzero(np.r_[True, np.diff(stamps) > 0])
    t = stamps[rows]

    def column(key):
        return data[key].data().T[rows]
    return NativeLog(
        t=t.copy(),
        joint_names=list(sim.joint_names),
        q=column("q"),
        v=column("v"),
        tau=column("tau"),
        torque_kind=sim.sensor.torque_kind,
        X_PO_true=column("X_PO").reshape(-1, 4, 4),
        X_PO_init=sim.X_PO_init.GetAsMatrix4(),
        contact_link_names=list(sim.link_names),
        in_contact=column("in_contact") > 0.5,
        scenario=name,
        seed=seed,
    )
