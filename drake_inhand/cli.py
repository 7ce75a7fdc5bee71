"""The ``drake-inhand`` command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _simulate(args) -> int:
    from drake_inhand.logs.native import save_native_log
    from drake_inhand.scenario import load_scenario, resolve_scenario_path
    from drake_inhand.simulate import run_simulation
    from drake_inhand.visualize import start_meshcat

    name, scenario = load_scenario(args.scenario)
    where = str(resolve_scenario_path(args.scenario))
    meshcat = start_meshcat() if (args.meshcat or args.html) else None
    if args.meshcat:
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    if args.no_estimator:
        scenario.estimator.enabled = False
    if args.estimator_period is not None:
        scenario.estimator.period = args.estimator_period
        scenario.estimator.validate(where)
    result = run_simulation(
        name, scenario, seed=args.seed, duration=args.duration, meshcat=meshcat,
        html=args.html, realtime_rate=1.0 if args.meshcat else 0.0,
        progress=not args.quiet, where=where)
    summary = result.summary()
    truth = summary["truth"]
    print(f"{name} (seed {args.seed}): {summary['duration_s']:.2f} s simulated at "
          f"{summary['realtime_factor']:.2f}x real time; object held: {summary['object_held']}")
    print(f"  true object motion in the palm frame: {truth['displacement_mm']:.1f} mm, "
          f"{truth['rotation_deg']:.1f} deg (range about the main axis "
          f"{truth['rotation_range_deg']:.1f} deg)")
    if "estimator" in summary:
        _print_estimator(summary["estimator"], scenario.estimator.period)
    if args.log:
        args.log.parent.mkdir(parents=True, exist_ok=True)
        save_native_log(args.log, result.log)
        print(f"  log: {args.log}")
    if result.html_path:
        print(f"  recording: {result.html_path}")
    if args.summary:
        args.summary.parent.mkdir(parents=True, exist_ok=True)
        args.summary.write_text(json.dumps(summary, indent=2) + "\n")
        print(f"  summary: {args.summary}")
    if args.meshcat and sys.stdin.isatty():
        input("Meshcat is still serving; press Enter to quit. ")
    return 0


def _print_estimator(est: dict, period: float) -> None:
    kind = "tilt" if "final_tilt_error_deg" in est else "orientation"
    print(f"  estimator ({1e3 * period:g} ms period): final error "
          f"{est['final_position_error_mm']:.1f} mm, {est['final_orientation_error_deg']:.1f} deg "
          f"{kind}; no tracking {est['no_tracking_position_error_mm']:.1f} mm, "
          f"{est['no_tracking_orientation_error_deg']:.1f} deg")
    print(f"  contacts: F1 {est['contact_f1']:.2f} (precision {est['contact_precision']:.2f}, "
          f"recall {est['contact_recall']:.2f}), {est['contacts_added']} added, "
          f"{est['contacts_removed']} removed; NEES mean {est['nees_mean']:.1f} "
          f"({est['nees_dof']} dof); step {est['step_time_ms_median']:.2f} ms median; "
          f"{est['rejected_samples']} samples rejected")


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="drake-inhand",
        description="In-hand object pose estimation from joint positions and torques.")
    commands = parser.add_subparsers(dest="command", required=True)
    sim = commands.add_parser("simulate", help="simulate a grasp scenario")
    sim.add_argument("scenario", help="a scenario name in diagrams/ or a path to a YAML file")
    sim.add_argument("--duration", type=float, default=None, help="sim time (s)")
    sim.add_argument("--seed", type=int, default=0, help="seed of sensor noise and errors")
    sim.add_argument("--meshcat", action="store_true",
                     help="serve a live Meshcat view on 127.0.0.1 and run at real-time rate")
    sim.add_argument("--html", type=Path, help="write a self-contained Meshcat recording")
    sim.add_argument("--log", type=Path, help="write the native .npz log")
    sim.add_argument("--summary", type=Path, help="write a JSON summary")
    sim.add_argument("--no-estimator", action="store_true", help="simulate without the estimator")
    sim.add_argument("--estimator-period", type=float, default=None,
                     help="override the estimator's period (s)")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    sim.set_defaults(run=_simulate)
    evaluate = commands.add_parser(
        "evaluate", help="every scenario over seeds with the estimator; prints the median table",
        add_help=False)
    evaluate.set_defaults(run=_evaluate)
    return parser


def _evaluate(args) -> int:
    from drake_inhand.evaluate import main as evaluate_main

    return evaluate_main(args.rest)


def main(argv: list[str] | None = None) -> int:
    args, rest = make_parser().parse_known_args(argv)
    if args.command != "evaluate" and rest:
        make_parser().error(f"unrecognized arguments: {' '.join(rest)}")
    args.rest = rest
    from drake_inhand.scenario import ScenarioError

    try:
        return args.run(args)
    except (ScenarioError, ValueError, FileNotFoundError) as error:
        print(f"drake-inhand {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
