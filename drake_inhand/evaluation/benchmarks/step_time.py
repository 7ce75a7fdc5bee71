"""Estimator step time in the closed loop, at a chosen period (default 1 ms).

    python -m drake_inhand.evaluation.benchmarks.step_time --period 0.001 --json out/step_time.json

(``--numpy-update``: the update in numpy, the reference, instead of compiled.)

Per scenario: the wall time of the filter step itself (median and p95 over the steps with
at least ``--min-contacts`` active contacts, detection included) in the closed loop, the
whole cost per step in the loop (from the simulation's wall time with and without the
estimator: Drake's state copy and the LeafSystem calls included), and the step when the run's
own log is replayed through ``LogReplaySource -> InHandPoseEstimator`` (no physics between
the steps, as on a robot: in the loop, the simulator evicts the filter's data from the caches
between two steps).

Each run is repeated ``--repeats`` times: on a shared machine one run's median moves by
±30 % with the neighbours' load. The numbers are the medians over the runs (of each run's
median and p95), and the spread of the run medians is printed with them.
"""

from __future__ import annotations

import copy
import json
import sys
from pathlib import Path

import numpy as np

from drake_inhand.evaluation.benchmarks import command_parser
from drake_inhand.evaluation.benchmarks.realtime import machine_info
from drake_inhand.logs.atomic_files import write_text_atomically
from drake_inhand.logs.joint_log import from_native
from drake_inhand.sim.replay import prepare_log, run_replay
from drake_inhand.sim.scenario import load_scenario
from drake_inhand.sim.simulate import run_simulation

TARGET_MS = 1.0


def measure(name: str, period: float, min_contacts: int, repeats: int,
            compiled_update: bool = True) -> dict:
    _, scenario = load_scenario(name)
    without = copy.deepcopy(scenario)
    without.estimator.enabled = False
    scenario.estimator.period = period
    scenario.estimator.compiled_update = compiled_update
    loop, replay, costs, factors = [], [], [], []
    for _ in range(repeats):
        baseline = run_simulation(name, without, seed=0, progress=False)
        result = run_simulation(name, scenario, seed=0, progress=False)
        loop.append(busy_step_times(result.estimate, min_contacts))
        steps = len(result.estimate.t)
        costs.append(1e3 * (result.wall_time_s - baseline.wall_time_s) / steps)
        factors.append(result.realtime_factor)
        prepared = prepare_log(from_native(result.log, name), result.log.joint_names)
        replayed = run_replay(name, copy.deepcopy(scenario), prepared, progress=False)
        replay.append(busy_step_times(replayed.estimate, min_contacts))
    return {
        "scenario": name,
        "period_s": period,
        "compiled_update": compiled_update,
        "repeats": repeats,
        "steps": steps,
        "steps_with_min_contacts": len(loop[0]),
        "min_contacts": min_contacts,
        **over_runs("step_time", loop),
        **over_runs("replay_step_time", replay),
        "loop_cost_ms_per_step": float(np.median(costs)),
        "realtime_factor": float(np.median(factors)),
    }


def over_runs(prefix: str, runs: list[np.ndarray]) -> dict:
    """Medians over the runs of each run's median and p95 (ms), and the run medians;
    None where a run has no busy step."""
    if any(len(times) == 0 for times in runs):
        return {f"{prefix}_ms_median": None, f"{prefix}_ms_p95": None,
                f"{prefix}_ms_run_medians": None}
    medians = [float(np.median(times)) for times in runs]
    return {f"{prefix}_ms_median": float(np.median(medians)),
            f"{prefix}_ms_p95": float(np.median([np.percentile(t, 95) for t in runs])),
            f"{prefix}_ms_run_medians": medians}


def busy_step_times(estimate, min_contacts: int) -> np.ndarray:
    """Step wall times (ms) of the steps with at least ``min_contacts`` contacts."""
    diagnostics = estimate.diagnostics
    return diagnostics["step_time_s"][diagnostics["num_contacts"] >= min_contacts] * 1e3


def main(argv=None) -> int:
    parser = command_parser("drake_inhand.evaluation.benchmarks.step_time", __doc__)
    parser.add_argument("--scenarios", nargs="+", default=["fingertip_grasp", "power_grasp"])
    parser.add_argument("--period", type=float, default=0.001)
    parser.add_argument("--min-contacts", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3,
                        help="runs per scenario; their medians are reported (default 3)")
    parser.add_argument("--numpy-update", action="store_true",
                        help="run the update in numpy, the reference, not compiled")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be at least 1, got {args.repeats}")
    results = [measure(name, args.period, args.min_contacts, args.repeats,
                       compiled_update=not args.numpy_update) for name in args.scenarios]
    print(f"estimator at {1e3 * args.period:g} ms, update "
          f"{'in numpy' if args.numpy_update else 'compiled'}; steps with >= "
          f"{args.min_contacts} contacts; medians over {args.repeats} runs (each run's median "
          f"listed below its row)")
    print(f"{'scenario':<18} | {'steps':>6} | {'median ms':>9} | {'p95 ms':>7} | "
          f"{'loop ms/step':>12} | {'RTF':>4} | replay median ms | replay p95 ms")
    for r in results:
        print(f"{r['scenario']:<18} | {r['steps_with_min_contacts']:>6} | "
              f"{_ms(r['step_time_ms_median']):>9} | {_ms(r['step_time_ms_p95']):>7} | "
              f"{r['loop_cost_ms_per_step']:>12.3f} | {r['realtime_factor']:>4.2f} | "
              f"{_ms(r['replay_step_time_ms_median']):>16} | "
              f"{_ms(r['replay_step_time_ms_p95'])}")
        for key in ("step_time_ms_run_medians", "replay_step_time_ms_run_medians"):
            if r[key]:
                print(f"  {key}: [{', '.join(f'{m:.3f}' for m in r[key])}]")
    if args.json:
        write_text_atomically(args.json, json.dumps({
            "machine": machine_info(), "target_ms": TARGET_MS, "results": results},
            indent=2) + "\n")
        print(f"numbers: {args.json}")
    slow = [f"{r['scenario']} ({where})" for r in results
            for where, key in (("loop", "step_time_ms_median"),
                               ("replay", "replay_step_time_ms_median"))
            if r[key] is None or r[key] > TARGET_MS]
    if slow:
        print(f"step time above {TARGET_MS} ms median (or no busy steps): {', '.join(slow)}",
              file=sys.stderr)
    return 1 if slow else 0


def _ms(value: float | None) -> str:
    return "none" if value is None else f"{value:.3f}"


if __name__ == "__main__":
    raise SystemExit(main())
