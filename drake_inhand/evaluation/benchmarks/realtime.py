"""Real-time factor of the simulated scenarios:
``python -m drake_inhand.evaluation.benchmarks.realtime``.

Runs each scenario for its full duration with Meshcat and the progress bar off, ``--repeats``
times, prints a table and optionally writes the numbers with the machine's description to
JSON. The wall time is that of ``Simulator.AdvanceTo`` only (as in the ``simulate`` command's
real-time factor); building the diagram is timed separately (``build_and_run_wall_s``).
Exits with 1, naming the scenarios, if any run is slower than real time or drops the object.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

from drake_inhand.logs.atomic_files import write_text_atomically
from drake_inhand.sim.scenario import load_scenario, scenario_names
from drake_inhand.sim.simulate import run_simulation

# A run must simulate at least this many sim seconds per wall second.
MIN_REALTIME_FACTOR = 1.0


def machine_info() -> dict:
    """Platform, Python, Drake version and CPU count of this machine."""
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:  # not on every platform
        affinity = None
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "python": platform.python_version(),
        "drake": importlib.metadata.version("drake"),
        "cpu_count": os.cpu_count(),
        "cpus_usable": affinity,
    }


def benchmark_scenario(name: str, repeats: int, *, with_estimator: bool = True,
                       estimator_period: float | None = None) -> dict:
    """``repeats`` full-duration runs of scenario ``name``.

    Returns the per-run numbers and their summary: ``wall_s`` is the median AdvanceTo wall
    time and ``realtime_factor`` = ``sim_s / wall_s``; ``object_held`` is true only if it
    was held at the end of every run.
    """
    _, scenario = load_scenario(name)
    scenario.estimator.enabled = with_estimator
    if estimator_period is not None:
        scenario.estimator.period = estimator_period
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = run_simulation(name, scenario, seed=0, meshcat=None, progress=False,
                                realtime_rate=0.0)
        total = time.perf_counter() - start
        runs.append({
            "wall_s": result.wall_time_s,
            "build_and_run_wall_s": total,
            "realtime_factor": result.realtime_factor,
            "object_held": result.summary()["object_held"],
        })
    wall = statistics.median(run["wall_s"] for run in runs)
    return {
        "scenario": name,
        "estimator_period_s": scenario.estimator.period if with_estimator else None,
        "sim_s": scenario.duration,
        "wall_s": wall,
        "realtime_factor": scenario.duration / wall,
        "object_held": all(run["object_held"] for run in runs),
        "runs": runs,
    }


def format_table(results: list[dict]) -> str:
    header = f"{'scenario':<18} | {'sim s':>6} | {'wall s':>7} | {'real-time factor':>16} | held"
    lines = [header, "-" * len(header)]
    for result in results:
        lines.append(f"{result['scenario']:<18} | {result['sim_s']:>6.2f} | "
                     f"{result['wall_s']:>7.3f} | {result['realtime_factor']:>16.2f} | "
                     f"{result['object_held']}")
    return "\n".join(lines)


def failures(results: list[dict]) -> list[str]:
    """One message per scenario that is slower than real time or drops the object."""
    messages = []
    for result in results:
        if result["realtime_factor"] < MIN_REALTIME_FACTOR:
            messages.append(f"{result['scenario']}: real-time factor "
                            f"{result['realtime_factor']:.2f} < {MIN_REALTIME_FACTOR:g}")
        if not result["object_held"]:
            messages.append(f"{result['scenario']}: object not held at the end of the run")
    return messages


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m drake_inhand.evaluation.benchmarks.realtime",
        description="Real-time factor of the simulated scenarios (full duration, no Meshcat).")
    parser.add_argument("--scenarios", nargs="+", choices=scenario_names(),
                        default=scenario_names(), help="scenarios to run (default: all)")
    parser.add_argument("--repeats", type=int, default=1, help="runs per scenario (default 1)")
    parser.add_argument("--no-estimator", action="store_true",
                        help="simulate without the estimator in the loop")
    parser.add_argument("--estimator-period", type=float, default=None,
                        help="estimator period (s); default: the scenario's")
    parser.add_argument("--json", type=Path, help="write the numbers to this JSON file")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    machine = machine_info()
    print(f"drake {machine['drake']}, python {machine['python']}, {machine['platform']}, "
          f"{machine['cpu_count']} CPUs; {args.repeats} run(s) per scenario", flush=True)
    mode = ("without the estimator" if args.no_estimator else
            f"with the estimator ({args.estimator_period or 'scenario'} s period)")
    print(f"closed loop {mode}", flush=True)
    results = [benchmark_scenario(name, args.repeats, with_estimator=not args.no_estimator,
                                  estimator_period=args.estimator_period)
               for name in args.scenarios]
    print(format_table(results))
    if args.json:
        report = {"machine": machine, "repeats": args.repeats, "mode": mode,
                  "min_realtime_factor": MIN_REALTIME_FACTOR, "scenarios": results}
        write_text_atomically(args.json, json.dumps(report, indent=2) + "\n")
        print(f"numbers: {args.json}")
    messages = failures(results)
    for message in messages:
        print(f"realtime benchmark: FAILED: {message}", file=sys.stderr)
    return 1 if messages else 0


if __name__ == "__main__":
    sys.exit(main())
