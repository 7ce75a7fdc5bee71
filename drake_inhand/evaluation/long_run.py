"""The long run: 10⁵ estimator steps with contacts coming and going.

    drake-inhand bench --long-run 100000 --out out/bench

A simulated grasp is replayed forwards and then backwards (the hand closes, then opens along
the same path, the velocities negated; the torques are kept, so on the way back the damping
term of τ_ext, 0.1 N·m·s/rad times v, has the wrong sign: a stress test, not physics), cycle
after cycle, through
``LogReplaySource -> InHandPoseEstimator`` at 1 ms. After every step the full covariance is
checked for symmetry and positive definiteness; the process's resident memory is read every
``MEMORY_EVERY`` steps, and the step time of the first and the last whole cycle are compared.
Each cycle is a new grasp: at its start (hand open, no contacts) the estimator is given the
"vision" estimate again, as a robot would before it grasps. Without that, the estimate left
behind by one release drifts, and after a few cycles the fingers no longer meet it.
"""

from __future__ import annotations

import copy
import os
import time

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from tqdm import tqdm

from drake_inhand.estimation import ekf
from drake_inhand.sim.scenario import estimation_setup, load_scenario
from drake_inhand.sim.simulate import run_simulation
from drake_inhand.sim.simulation import add_estimator, initial_pose_covariance
from drake_inhand.systems.replay_source import LogReplaySource
from drake_inhand.systems.sensors import STAMP_TOLERANCE

MEMORY_EVERY = 1000
# Counts of the filter state summed over the cycles (each cycle starts a fresh state).
COUNTERS = ("contacts_added", "contacts_removed", "rejected_samples")
# Pass marks of the bench: resident memory may grow by this much after the first cycle
# (bytes), and the last cycle's median step may be this much slower than the first's.
MAX_MEMORY_GROWTH = 8 * 2**20
MAX_STEP_TIME_RATIO = 1.25


def palindrome(t, q, v, tau, num_samples: int):
    """``num_samples`` samples of the log played forwards and backwards, over and over, at the
    log's own sample interval: (t, q, v, tau, cycle length)."""
    forward = np.arange(len(t))
    back = forward[-2:0:-1]
    cycle = np.concatenate([forward, back])
    sign = np.concatenate([np.ones(len(forward)), -np.ones(len(back))])
    index = np.resize(cycle, num_samples)
    v_sign = np.resize(sign, num_samples)[:, None]
    dt = float(np.median(np.diff(t)))
    return np.arange(num_samples) * dt, q[index], v[index] * v_sign, tau[index], len(cycle)


def resident_memory() -> int | None:
    """Resident set size of this process (bytes), where /proc tells it."""
    try:
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


def run_long(steps: int, *, scenario_name: str = "fingertip_grasp", grasp_duration=None,
             period: float = 0.001, seed: int = 0, progress: bool = True) -> dict:
    if steps < 2:
        raise ValueError(f"--long-run: expected at least 2 steps, got {steps}")
    _, scenario = load_scenario(scenario_name)
    grasp = copy.deepcopy(scenario)
    grasp.estimator.enabled = False
    log = run_simulation(scenario_name, grasp, seed=seed, duration=grasp_duration,
                         progress=False).log
    # One sample per step: the sensor's interval must be the estimator's period.
    t, q, v, tau, cycle = palindrome(log.t, log.q, log.v, log.tau, steps)
    if not np.isclose(t[1] - t[0], period):
        raise ValueError(f"long run: the log's interval {t[1] - t[0]} s is not the period "
                         f"{period} s")
    scenario.estimator.period = period
    builder = DiagramBuilder()
    source = builder.AddSystem(LogReplaySource(t, q, v, tau))
    X_PO_init = RigidTransform(log.X_PO_init)
    setup = estimation_setup(scenario, X_PO_init)
    setup.sensing.torque_kind = log.torque_kind
    estimator, _ = add_estimator(
        builder, setup, [source.GetOutputPort(name) for name in ("q", "v", "tau", "sample_time")],
        loggers=False, X_PO_init=X_PO_init)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    context = estimator.GetMyContextFromRoot(simulator.get_context())
    # Written through now: np.zeros maps its pages lazily, and they would become resident as
    # the run fills them, 16 bytes a step, read as the estimator's memory growing.
    step_times, contacts, memory = np.full(steps, np.nan), np.full(steps, -1), []
    max_dim, not_spd = 0, []
    bar = None
    if progress:
        bar = tqdm(total=steps, desc="long run", unit="step")
    start = time.perf_counter()
    totals = dict.fromkeys(COUNTERS, 0)
    for k in range(steps):
        if k and k % cycle == 0:
            finished = estimator.filter_state(context)
            for name in COUNTERS:
                totals[name] += getattr(finished, name)
            estimator.SetStateEstimateAndCovariance(context, X_PO_init,
                                                    initial_pose_covariance(scenario))
        simulator.AdvanceTo(t[k] + STAMP_TOLERANCE)
        state = estimator.filter_state(context)
        if not ekf.is_symmetric_positive_definite(state.P):
            not_spd.append(k)
        step_times[k] = estimator.step_timer.last()
        contacts[k] = state.num_contacts
        max_dim = max(max_dim, state.P.shape[0])
        if k % MEMORY_EVERY == 0:
            memory.append((k, resident_memory()))
        if bar is not None and k % 500 == 0:
            bar.update(min(500, steps - bar.n))
    wall = time.perf_counter() - start
    if bar is not None:
        bar.close()
    for name in COUNTERS:
        totals[name] += getattr(state, name)
    return summarise_long_run(state, totals, step_times, contacts, memory, not_spd, max_dim,
                              cycle, scenario_name, period, wall)


def summarise_long_run(state, totals, step_times, contacts, memory, not_spd, max_dim, cycle,
                       scenario_name, period, wall) -> dict:
    steps = len(step_times)
    whole = steps // cycle
    first_ms = last_ms = None
    if whole >= 2:
        first_ms = 1e3 * float(np.median(step_times[:cycle]))
        last_ms = 1e3 * float(np.median(step_times[(whole - 1) * cycle: whole * cycle]))
    after_first = [m for k, m in memory if k >= cycle and m is not None]
    growth = (after_first[-1] - after_first[0]) if len(after_first) >= 2 else None
    touching = contacts > 0
    return {
        "scenario": scenario_name,
        "period_s": period,
        "steps": steps,
        "cycle_steps": cycle,
        "whole_cycles": whole,
        "wall_time_s": wall,
        "contacts_added": int(totals["contacts_added"]),
        "contacts_removed": int(totals["contacts_removed"]),
        "times_all_contacts_lost": int(np.sum(touching[:-1] & ~touching[1:])),
        "max_contacts": int(contacts.max(initial=0)),
        "max_state_dim": int(max_dim),
        "steps_not_spd": len(not_spd),
        "first_not_spd_step": not_spd[0] if not_spd else None,
        "estimate_finite": bool(np.isfinite(state.R_PO).all() and np.isfinite(state.p_PO).all()),
        "rejected_samples": int(totals["rejected_samples"]),
        "recent_events_kept": len(state.recent_events),
        "memory_bytes": [[int(k), m] for k, m in memory],
        "memory_growth_after_first_cycle_bytes": growth,
        "step_time_ms_first_cycle_median": first_ms,
        "step_time_ms_last_cycle_median": last_ms,
        "step_time_ratio_last_to_first": (last_ms / first_ms) if first_ms else None,
    }


def long_run_verdict(result: dict) -> list[str]:
    """What the long run failed, in words (empty: passed)."""
    failures = []
    if result["steps_not_spd"]:
        failures.append(f"P not symmetric positive definite at {result['steps_not_spd']} "
                        f"steps, first {result['first_not_spd_step']}")
    if not result["estimate_finite"]:
        failures.append("the estimate is not finite")
    if result["times_all_contacts_lost"] < 1 or result["contacts_removed"] < 1:
        failures.append("contacts never came and went")
    growth = result["memory_growth_after_first_cycle_bytes"]
    if growth is not None and growth > MAX_MEMORY_GROWTH:
        failures.append(f"memory grew by {growth / 2**20:.1f} MiB after the first cycle")
    ratio = result["step_time_ratio_last_to_first"]
    if ratio is not None and ratio > MAX_STEP_TIME_RATIO:
        failures.append(f"the last cycle's step is {ratio:.2f}x the first's")
    return failures


def format_long_run(result: dict) -> str:
    growth = result["memory_growth_after_first_cycle_bytes"]
    ratio = result["step_time_ratio_last_to_first"]
    lines = [
        f"Long run: {result['steps']} steps of {result['scenario']} at "
        f"{1e3 * result['period_s']:g} ms, {result['whole_cycles']} whole grasp/release "
        f"cycles of {result['cycle_steps']} steps, {result['wall_time_s']:.0f} s.",
        f"- contacts added {result['contacts_added']}, removed {result['contacts_removed']}, "
        f"all lost {result['times_all_contacts_lost']} times; at most "
        f"{result['max_contacts']} (state dimension {result['max_state_dim']})",
        f"- P not symmetric positive definite at {result['steps_not_spd']} steps; estimate "
        f"finite: {result['estimate_finite']}",
        "- resident memory growth after the first cycle: "
        + ("not measured" if growth is None else f"{growth / 2**20:+.2f} MiB"),
        "- median step, first and last whole cycle: "
        + ("needs two cycles" if ratio is None else
           f"{result['step_time_ms_first_cycle_median']:.3f} ms, "
           f"{result['step_time_ms_last_cycle_median']:.3f} ms (ratio {ratio:.2f})"),
    ]
    failures = long_run_verdict(result)
    lines.append("- verdict: " + ("passed" if not failures else "FAILED: " + "; ".join(failures)))
    return "\n".join(lines) + "\n"
