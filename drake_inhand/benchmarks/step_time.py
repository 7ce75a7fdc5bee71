"""Estimator step time in the closed loop, at a chosen period (default 1 ms).

    python -m drake_inhand.benchmarks.step_time --period 0.001 --json out/step_time.json

Per scenario: the wall time of the filter step itself (median and p95 over the steps with
at least ``--min-contacts`` active contacts, detection included) in the closed loop, the
whole cost per step in the loop (from the simulation's wall time with and without the
estimator: Drake's state copy and the LeafSystem calls included), and the step when the run's
own log is replayed through ``LogReplaySource -> InHandPoseEstimator`` (no physics between
the steps, as on a robot: in the loop, the simulator evicts the filter's data from the caches
between two steps).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path

import numpy as np

from drake_inhand.benchmarks.realtime import machine_info
from drake_inhand.logs.joint_log import from_native
from drake_inhand.replay import prepare_log, run_replay
from drake_inhand.scenario import load_scenario
from drake_inhand.simulate import run_simulation

TARGET_MS = 1.0


def measure(name: str, period: float, min_contacts: int) -> dict:
    _, scenario = load_scenario(name)
    without = copy.deepcopy(scenario)
    without.estimator.enabled = False
    baseline = run_simulation(name, without, seed=0, progress=False)
    scenario.estimator.period = period
    result = run_simulation(name, scenario, seed=0, progress=False)
    step_times = busy_step_times(result.estimate, min_contacts)
    steps = len(result.estimate.t)
    prepared = prepare_log(from_native(result.log, name), result.log.joint_names)
    replayed = run_replay(name, copy.deepcopy(scenario), prepared, progress=False)
    replay_times = busy_step_times(replayed.estimate, min_contacts)
    return {
        "scenario": name,
        "period_s": period,
        "steps": steps,
        "steps_with_min_contacts": len(step_times),
        "min_contacts": min_contacts,
        "step_time_ms_median": float(np.median(step_times)) if len(step_times) else None,
        "step_time_ms_p95": float(np.percentile(step_times, 95)) if len(step_times) else None,
        "replay_step_time_ms_median": (float(np.median(replay_times)) if len(replay_times)
                                       else None),
        "replay_step_time_ms_p95": (float(np.percentile(replay_times, 95))
                                    if len(replay_times) else None),
        "loop_cost_ms_per_step": 1e3 * (result.wall_time_s - baseline.wall_time_s) / steps,
        "realtime_factor": result.realtime_factor,
    }


def busy_step_times(estimate, min_contacts: int) -> np.ndarray:
    """Step wall times (ms) of the steps with at least ``min_contacts`` contacts."""
    diagnostics = estimate.diagnostics
    return diagnostics["step_time_s"][diagnostics["num_contacts"] >= min_contacts] * 1e3


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m drake_inhand.benchmarks.step_time",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["fingertip_grasp", "power_grasp"])
    parser.add_argument("--period", type=float, default=0.001)
    parser.add_argument("--min-contacts", type=int, default=4)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    results = [measure(name, args.period, args.min_contacts) for name in args.scenarios]
    print(f"estimator at {1e3 * args.period:g} ms; steps with >= {args.min_contacts} contacts")
    print(f"{'scenario':<18} | {'steps':>6} | {'median ms':>9} | {'p95 ms':>7} | "
          f"{'loop ms/step':>12} | {'RTF':>4} | replay median ms | replay p95 ms")
    for r in results:
        print(f"{r['scenario']:<18} | {r['steps_with_min_contacts']:>6} | "
              f"{r['step_time_ms_median']:>9.3f} | {r['step_time_ms_p95']:>7.3f} | "
              f"{r['loop_cost_ms_per_step']:>12.3f} | {r['realtime_factor']:>4.2f} | "
              f"{r['replay_step_time_ms_median']:>16.3f} | {r['replay_step_time_ms_p95']:.3f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"machine": machine_info(), "target_ms": TARGET_MS,
                                         "results": results}, indent=2) + "\n")
        print(f"numbers: {args.json}")
    slow = [f"{r['scenario']} ({where})" for r in results
            for where, key in (("loop", "step_time_ms_median"),
                               ("replay", "replay_step_time_ms_median"))
            if r[key] is None or r[key] > TARGET_MS]
    if slow:
        print(f"step time above {TARGET_MS} ms median (or no busy steps): {', '.join(slow)}",
              file=sys.stderr)
    return 1 if slow else 0


if __name__ == "__main__":
    raise SystemExit(main())
