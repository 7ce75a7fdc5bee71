"""The paper's Exp. 3 protocol: tracking starts with the grasp already made, at the
manipulation.

    python -m drake_inhand.evaluation.benchmarks.manipulation --seeds 0-9 \
        --json out/manipulation.json

In Pfanne & Chalon's Exp. 3 the brush was already held when the estimate began: the vision
system gave the initial pose of the grasped brush, and the fingers turned it back and forth.
``drake-inhand evaluate`` starts every run before the hand closes, so the in-hand rotation
is also judged on the grasp's closing, in which the brush settles into the fingers. Here
each seed is simulated once without the estimator, and its log is replayed
from the start of the manipulation (the waypoint before the first ``manipulate`` one, or
``--start``): from the vision estimate taken then (truth at that instant plus the seed's
error, σ as the scenario states), and from the true pose. The estimator finds its contacts
at its first steps. No tracking keeps the initial estimate, so its error from the true pose
is how far the object moves in the window.

It also feeds the motion model (6) the simulator's own contacts, before the window (the
grasp's closing) and in it, and prints how much of the object's motion it misses in the
steps in which the object moves: with the joints exact (the scenario simulated once more,
read by an ideal sensor) and with the seed's readings, their motion as the estimator fuses
them. And it prints
which links touch the object in the window, and how often each one comes and goes: in the
paper's Exp. 3 the same links stayed in contact throughout. ``--contact-model`` simulates
with another contact model, as in ``drake-inhand evaluate``.
"""

from __future__ import annotations

import dataclasses as dc
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform

from drake_inhand.estimation import grasp_models as gm
from drake_inhand.estimation.estimator_config import parse_override
from drake_inhand.estimation.joint_readings import fused_joint_displacement
from drake_inhand.estimation.se3 import log_so3
from drake_inhand.evaluation.benchmarks import command_parser
from drake_inhand.evaluation.evaluate import (
    PAPER,
    RunJob,
    format_axes_table,
    job_scenario,
    median_table,
    parse_seeds,
    run_all,
    simulated_with,
    write_medians_and_runs,
)
from drake_inhand.logs.joint_log import from_native
from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.sim.replay import prepare_log, run_replay
from drake_inhand.sim.scenario import CONTACT_MODELS, estimation_setup
from drake_inhand.sim.simulate import manipulation_start, run_simulation
from drake_inhand.sim.simulation import vision_initial_estimate
from drake_inhand.systems.sensors import STAMP_TOLERANCE, JointSensorConfig
from drake_inhand.systems.truth import MIN_CONTACT_FORCE

DEFAULT_SCENARIO = "inhand_rotation"
STARTS = {False: "the vision estimate", True: "the true pose"}
# The parts of a run the motion model is checked on, and the rotation damping it is run with.
MOTION_PARTS = {"before": "before the window", "window": "the window"}
DAMPINGS = ("none", "scenario")
SHARES = ("rotation_error_share", "translation_error_share")
MOTION_KEYS = (*SHARES, "moving_steps", "rotation_path", "translation_path")
# A link the simulator has in contact is looked for this close to the object (m): its
# point and normal come from the model's query at the true pose.
CONTACT_DISTANCE = 0.005
# A step counts as moving when the object turns by this much (rad) or its origin moves by
# this much (m) in it.
MOVING = np.array([np.radians(0.5), 0.0005])


@dc.dataclass(frozen=True)
class WindowJob:
    """One seed's replay from ``start`` (s; None: the scenario's manipulation start)."""

    run: RunJob
    start: float | None = None


def window_start(job: WindowJob) -> float:
    """The time (s) the replay starts at, inside the simulated run."""
    scenario = job_scenario(job.run)
    start = manipulation_start(scenario) if job.start is None else job.start
    duration = scenario.duration if job.run.duration is None else job.run.duration
    if not 0.0 <= start < duration:
        raise ValueError(f"{job.run.scenario}: --start must lie in [0, {duration}) s, the "
                         f"run's duration; got {start} s")
    return start


def log_from(log, start: float):
    """The JointLog ``log`` from its first sample at or after ``start`` (s)."""
    window = log.rows(log.t >= start - STAMP_TOLERANCE)
    if window.num_samples < 2:
        raise ValueError(f"{log.source}: fewer than 2 samples from {start} s on")
    return window


def true_contact_motion(model, log, period: float, rotation_damping_length: float,
                        sigma_q: float = 0.0, sigma_v: float = 0.0) -> dict:
    """The motion model (6) fed the simulator's own contacts over ``log`` (a JointLog with
    truth): per estimator period in which the object moves (``MOVING``), the object twist
    (Gᵀ)⁺ J Δq from the links in contact at the step's start (their points at the true
    pose) against the true motion. The joints' motion Δq is the logged readings' as the
    estimator fuses them (``fused_joint_displacement`` with the sensor's σ_q and σ_v; with
    zeros, the difference of the readings). Returns the summed size of the per-step errors as
    shares of the summed true motion, in rotation and in translation of O's origin (what the
    model explains even with the contacts right), the number of moving steps, and that summed
    true motion (the path: rad, m)."""
    if log.num_samples < 2:  # nothing before a window that starts the run
        return {"rotation_error_share": 0.0, "translation_error_share": 0.0, "moving_steps": 0,
                "rotation_path": 0.0, "translation_path": 0.0}
    if log.v is None:
        raise ValueError(f"{log.source}: the motion check needs joint velocities")
    columns = [log.joint_names.index(name) for name in model.joint_names]
    links = [model.link_names.index(name) for name in log.contact_link_names]
    stride = max(1, int(round(period / float(np.median(np.diff(log.t))))))
    samples = np.arange(len(log.t))
    errors, motions, steps = np.zeros(2), np.zeros(2), 0
    for a, b in zip(samples[:-stride:stride], samples[stride::stride], strict=True):
        X_a, X_b = log.X_PO_true[a], log.X_PO_true[b]
        touching = [link for link, on in zip(links, log.in_contact[a], strict=True) if on]
        model.set_configuration(log.q[a][columns], RigidTransform(X_a))
        found = [d for d in model.link_object_distances(CONTACT_DISTANCE) if d.link in touching]
        if not found:
            continue
        points, J = model.finger_points([d.link for d in found],
                                        np.array([d.p_LCf for d in found]))
        displacement = fused_joint_displacement(
            log.q[a][columns], log.q[b][columns], log.v[a][columns], log.v[b][columns],
            log.t[b] - log.t[a], sigma_q, sigma_v)
        v, w = gm.object_twist(X_a[:3, 3], points, J, displacement, rotation_damping_length)
        w_true = log_so3(X_b[:3, :3] @ X_a[:3, :3].T)
        v_true = X_b[:3, 3] - X_a[:3, 3]
        motion = np.array([np.linalg.norm(w_true), np.linalg.norm(v_true)])
        if np.all(motion < MOVING):
            continue  # the object stands: any squeeze of the fingers would count as error
        errors += [np.linalg.norm(w - w_true), np.linalg.norm(v - v_true)]
        motions += motion
        steps += 1
    share = errors / np.maximum(motions, 1e-12)
    return {"rotation_error_share": float(share[0]), "translation_error_share": float(share[1]),
            "moving_steps": steps, "rotation_path": float(motions[0]),
            "translation_path": float(motions[1])}


def true_contact_switches(log) -> dict:
    """Per link that the simulator has in contact at some sample of ``log``: the share of
    the samples in contact, and how often it switches between on and off."""
    on = np.asarray(log.in_contact, dtype=bool)
    switches = np.count_nonzero(np.diff(on.astype(np.int8), axis=0), axis=0)
    return {name: {"in_contact_share": float(on[:, i].mean()), "switches": int(switches[i])}
            for i, name in enumerate(log.contact_link_names) if on[:, i].any()}


def motion_check(model, log, start: float, scenario, ideal: bool = False) -> dict:
    """``true_contact_motion`` before ``start`` (s) and from it, without and with the
    scenario's rotation damping; the joints' motion as the estimator fuses the scenario
    sensor's readings, or, with ``ideal``, an ideal sensor's readings as they are."""
    config, sensor = scenario.estimator, scenario.sensor
    sigmas = (0.0, 0.0) if ideal else (sensor.sigma_q, sensor.sigma_v)
    lengths = dict(zip(DAMPINGS, (0.0, config.rotation_damping_length), strict=True))
    window = log_from(log, start)
    parts = {"before": log.rows(log.t <= window.t[0]), "window": window}
    return {part: {damping: true_contact_motion(model, part_log, config.period, length,
                                                *sigmas)
                   for damping, length in lengths.items()}
            for part, part_log in parts.items()}


def simulated_log(job: WindowJob, scenario, source: str):
    """``scenario`` simulated for the job's seed and duration without the estimator: a
    JointLog with truth, named ``source``."""
    simulated = dc.replace(scenario, estimator=dc.replace(scenario.estimator, enabled=False))
    return from_native(run_simulation(job.run.scenario, simulated, seed=job.run.seed,
                                      duration=job.run.duration, progress=False).log, source)


def ideal_sensor_log(job: WindowJob):
    """The job's scenario simulated without the estimator and read by an ideal sensor at the
    scenario's rate (no noise, bias, quantisation or faults): a JointLog with truth."""
    scenario = job_scenario(job.run)
    ideal = JointSensorConfig(rate_hz=scenario.sensor.rate_hz, sigma_q=0.0, sigma_v=0.0,
                              sigma_tau=0.0, torque_kind=scenario.sensor.torque_kind)
    return simulated_log(job, dc.replace(scenario, sensor=ideal),
                         f"{job.run.scenario}, ideal sensor")


def exact_motion(job: WindowJob) -> dict:
    """The motion model's check on ``ideal_sensor_log``: what (6) misses with the contacts
    and the joints right. The simulated motion does not depend on the seed (it draws the
    sensor noise and the vision error only), so one run per scenario serves every seed."""
    scenario = job_scenario(job.run)
    return {"scenario": job.run.scenario,
            "motion": motion_check(EstimatorModel(estimation_setup(scenario)),
                                   ideal_sensor_log(job),
                                   window_start(job), scenario, ideal=True)}


def replay_window(job: WindowJob) -> list[dict]:
    """Simulates the job's seed once without the estimator and replays its log from the
    window's start twice, from each of ``STARTS``; returns the two replays' summaries, each
    with the motion model's check of that simulation."""
    scenario = job_scenario(job.run)
    start = window_start(job)
    log = simulated_log(job, scenario, f"{job.run.scenario} seed {job.run.seed}")
    window = log_from(log, start)
    model = EstimatorModel(estimation_setup(scenario))
    motion = motion_check(model, log, start, scenario)
    runs = []
    for exact in STARTS:
        # The vision estimate of the grasped object: the truth then, with the seed's error
        # (none from the true pose, which job_scenario sets with exact_start).
        started = job_scenario(dc.replace(job.run, exact_start=exact))
        X_PO_init = vision_initial_estimate(started, RigidTransform(window.X_PO_true[0]),
                                            job.run.seed)
        prepared = prepare_log(dc.replace(window, X_PO_init=X_PO_init.GetAsMatrix4()),
                               model.joint_names)
        result = run_replay(job.run.scenario, started, prepared, progress=False)
        runs.append(result.summary() | {
            "true_contact_motion": motion, "true_contacts": true_contact_switches(window),
            "seed": job.run.seed, "start_s": float(window.t[0]),
            "exact_start": exact, "estimator_overrides": dict(job.run.estimator_overrides)})
    return runs


def format_table(tables: dict) -> str:
    """Per scenario and start: no tracking, EKF, the paper's Exp. 3 and contact F1."""
    lines = ["| scenario | estimate starts at | no tracking | EKF | paper (EKF) | contact F1 |",
             "|---|---|---|---|---|---|"]
    for start, table in tables.items():
        for name, row in table.items():
            mm, deg = PAPER.get(name, {"ekf": (None, None)})["ekf"]
            paper = "—" if mm is None else f"{mm:.1f} mm, {deg:.1f}°"
            lines.append(f"| {name} | {start} | {row['no_tracking_mm']:.1f} mm, "
                         f"{row['no_tracking_deg']:.1f}° | {row['ekf_mm']:.1f} mm, "
                         f"{row['ekf_deg']:.1f}° | {paper} | {row['contact_f1']:.2f} |")
    return "\n".join(lines)


def runs_per_seed(runs: list[dict]) -> dict:
    """Per scenario, one run per seed: both starts share their simulation, so the checks of
    the simulation are read from the runs from the vision estimate."""
    return {name: [run for run in runs if run["scenario"] == name and not run["exact_start"]]
            for name in dict.fromkeys(run["scenario"] for run in runs)}


def motion_medians(runs: list[dict]) -> dict:
    """Per scenario: medians over its seeds of the motion model's error shares with the
    simulator's contacts (``true_contact_motion``), without and with the rotation damping."""
    return {name: {part: {damping: {share: float(np.median(
        [run["true_contact_motion"][part][damping][share] for run in mine]))
        for share in MOTION_KEYS} for damping in DAMPINGS} for part in MOTION_PARTS}
        for name, mine in runs_per_seed(runs).items()}


def format_motion_table(measured: dict, ideal: dict, damping: dict) -> str:
    """Per scenario and part of the run with moving steps: their number, and the motion
    model's error shares there with the joints exact (``ideal``: an ideal sensor) and with
    the seed's readings (``measured``), without rotation damping (and with the scenario's
    ``damping`` length, m). The steps and the path are the ideal sensor's run's."""
    lines = ["| scenario | part | moving steps (path) | rotation error / rotation: exact joints "
             "| measured joints | translation error / translation: exact joints "
             "| measured joints |", "|---|---|---|---|---|---|---|"]
    for name, parts in ideal.items():
        for part, row in parts.items():
            if row["none"]["moving_steps"] == 0:
                continue
            cells = [f"{100 * table[name][part]['none'][share]:.0f} % "
                     f"({100 * table[name][part]['scenario'][share]:.0f} % with "
                     f"{100 * damping[name]:.0f} cm)"
                     for share in SHARES for table in (ideal, measured)]
            undamped = row["none"]
            path = (f"{undamped['moving_steps']:.0f} "
                    f"({np.degrees(undamped['rotation_path']):.0f}°, "
                    f"{1e3 * undamped['translation_path']:.0f} mm)")
            lines.append(f"| {name} | {MOTION_PARTS[part]} | {path} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def contact_medians(runs: list[dict]) -> dict:
    """Per scenario and link: medians over the seeds of ``true_contact_switches`` in the
    window (a link absent from a seed's window counts as never in contact there)."""
    absent = {"in_contact_share": 0.0, "switches": 0}
    table = {}
    for name, mine in runs_per_seed(runs).items():
        seen = [run["true_contacts"] for run in mine]
        links = dict.fromkeys(link for contacts in seen for link in contacts)
        table[name] = {link: {key: float(np.median([contacts.get(link, absent)[key]
                                                    for contacts in seen])) for key in absent}
                       for link in links}
    return table


def format_contact_table(table: dict) -> str:
    """Per scenario and link: the window's share in contact and switches (``contact_medians``)."""
    lines = ["| scenario | link | in contact (share of the window) | switches between on and off |",
             "|---|---|---|---|"]
    for name, links in table.items():
        for link, row in links.items():
            lines.append(f"| {name} | {link} | {100 * row['in_contact_share']:.1f} % | "
                         f"{row['switches']:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = command_parser("drake_inhand.evaluation.benchmarks.manipulation", __doc__)
    parser.add_argument("--scenarios", nargs="*", default=[DEFAULT_SCENARIO],
                        help=f"default: {DEFAULT_SCENARIO}")
    parser.add_argument("--seeds", default="0-9")
    parser.add_argument("--start", type=float, default=None,
                        help="replay from this time (s); default: the manipulation's start")
    parser.add_argument("--jobs", type=int, default=None, help="processes (default: cores)")
    parser.add_argument("--json", type=Path, default=None, help="write runs and medians")
    parser.add_argument("--estimator", action="append", default=[], metavar="FIELD=VALUE",
                        help="set an estimator setting (SI), e.g. q_contact_position=0")
    parser.add_argument("--contact-model", choices=CONTACT_MODELS, default="",
                        help="the simulator's contact model in place of each scenario's")
    args = parser.parse_args(argv)
    try:
        overrides = dict(parse_override(text) for text in args.estimator)
        seeds = parse_seeds(args.seeds)
        if "enabled" in overrides:
            raise ValueError("--estimator enabled: the replays always run the estimator")
        for name in args.scenarios:  # a bad --start or setting fails before any run
            window_start(WindowJob(RunJob(name, 0, estimator_overrides=overrides,
                                          label="manipulation",
                                          contact_model=args.contact_model), args.start))
    except ValueError as error:  # ScenarioError too
        parser.error(str(error))
    jobs = [WindowJob(RunJob(name, seed, estimator_overrides=overrides, label="manipulation",
                             contact_model=args.contact_model), args.start)
            for name in args.scenarios for seed in seeds]
    runs = [run for pair in run_all(jobs, processes=args.jobs, desc="manipulation",
                                    work=replay_window) for run in pair]
    tables = {STARTS[exact]: median_table([r for r in runs if r["exact_start"] == exact])
              for exact in STARTS}
    settings = "".join(f", estimator {field} = {value}" for field, value in overrides.items())
    print(f"Medians over seeds {args.seeds}, the estimator started at "
          f"{'the manipulation' if args.start is None else f'{args.start} s'} with the grasp "
          f"made{simulated_with(args.contact_model)}{settings}; no tracking keeps the initial "
          f"estimate.")
    print(format_table(tables))
    for start, table in tables.items():
        print(f"\nWhere the final error lies, started at {start} (per axis of the object "
              f"frame O, medians of |error| and of the filter's 1σ):")
        print(format_axes_table(table))
    motion = motion_medians(runs)
    ideal = {result["scenario"]: result["motion"] for result in run_all(
        [dc.replace(job, run=dc.replace(job.run, label="ideal sensor"))
         for job in jobs if job.run.seed == seeds[0]],
        processes=args.jobs, desc="ideal sensor", work=exact_motion)}
    damping = {name: job_scenario(RunJob(name, 0, estimator_overrides=overrides))
               .estimator.rotation_damping_length for name in motion}
    print(f"\nThe motion model (6) fed the simulator's own contacts, before the window (the "
          f"grasp's closing) and in it, in the estimator periods in which the object moves "
          f"(by {np.degrees(MOVING[0]):.1f}° or {1e3 * MOVING[1]:.1f} mm): the summed per-step "
          f"error as a share of the summed true motion, with the joints exact (an ideal "
          f"sensor) and with the seed's readings, their motion as the estimator fuses them "
          f"(medians over the seeds):")
    print(format_motion_table(motion, ideal, damping))
    contacts = contact_medians(runs)
    print(f"\nThe simulator's contacts in the window: each link that touches the object in it "
          f"(a contact force over {1e6 * MIN_CONTACT_FORCE:.0f} µN), the share of the window's "
          f"samples in contact and its switches between on and off (medians over the seeds):")
    print(format_contact_table(contacts))
    if args.json:
        write_medians_and_runs(args.json, tables | {
            "true_contact_motion": {"measured_joints": motion, "exact_joints": ideal},
            "true_contacts": contacts}, runs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
