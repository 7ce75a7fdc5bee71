"""The ``drake-inhand`` command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from drake_inhand.estimation.estimator_config import TORQUE_KINDS
from drake_inhand.evaluation.bench import main as bench_main
from drake_inhand.evaluation.evaluate import main as evaluate_main
from drake_inhand.evaluation.plots import plot_run
from drake_inhand.logs.joint_map import load_joint_map
from drake_inhand.logs.native import save_native_log
from drake_inhand.logs.open_log import open_log
from drake_inhand.logs.trajectory_files import write_csv, write_tum
from drake_inhand.model.directives import measured_joint_names
from drake_inhand.model.setup import SetupError, load_setup
from drake_inhand.sim.replay import prepare_log, run_replay
from drake_inhand.sim.scenario import (
    ScenarioError,
    estimation_setup,
    load_scenario,
    resolve_scenario_path,
)
from drake_inhand.sim.simulate import run_simulation
from drake_inhand.systems.estimator import joint_input_order
from drake_inhand.systems.visualize import start_meshcat


def _simulate(args) -> int:
    name, scenario = load_scenario(args.scenario)
    where = str(resolve_scenario_path(args.scenario))
    meshcat = start_meshcat() if (args.meshcat or args.html) else None
    if args.meshcat:
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    if args.no_estimator:
        scenario.estimator.enabled = False
        if args.plot:
            raise ValueError("--plot draws the estimate: it needs the estimator "
                             "(leave out --no-estimator)")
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
    log = result.log
    return _finish(args, summary, result.html_path, result.estimate, None,
                   log.contact_link_names, log.t, log.X_PO_true,
                   f"{name}, seed {args.seed}: estimate (solid) and truth (dashed)")


def _replay(args) -> int:
    log = open_log(args.log, topic=args.topic, channel=args.channel,
                   torque_kind=args.torque_kind)
    if args.setup is not None:
        name, where = args.setup.stem, str(args.setup)
        source = setup = load_setup(args.setup)
    else:
        scenario_name = args.scenario or log.scenario
        if not scenario_name:
            raise ValueError(f"{args.log}: the log does not name its hand and object; pass "
                             f"--setup FILE (an estimation setup) or --scenario NAME")
        name, source = load_scenario(scenario_name)
        where = str(resolve_scenario_path(scenario_name))
        setup = estimation_setup(source)
    if args.period is not None:
        source.estimator.period = args.period
        setup.estimator.period = args.period
    source.estimator.validate(where)
    joint_map = load_joint_map(args.joint_map) if args.joint_map else None
    model_joints = measured_joint_names(setup.hand_model, setup.palm_body)
    joint_input_order(setup.joint_names, model_joints, where)  # checks setup.joint_names
    # Indexed columns are the setup's joints in its order; the prepared log is in the model's.
    prepared = prepare_log(log, model_joints, joint_map,
                           str(args.joint_map) if args.joint_map else "joint map",
                           input_joints=setup.joint_names)
    for warning in prepared.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    meshcat = start_meshcat() if (args.meshcat or args.html) else None
    if args.meshcat:
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    result = run_replay(name, source, prepared, meshcat=meshcat, html=args.html,
                        realtime_rate=1.0 if args.meshcat else 0.0, progress=not args.quiet)
    summary = result.summary()
    start, end = prepared.log.time_span
    print(f"replayed {prepared.log.num_samples} samples of {args.log} ({end - start:.2f} s of "
          f"log) with {'setup' if args.setup else 'scenario'} {name} at "
          f"{summary['realtime_factor']:.2f}x real time")
    est, estimate = summary["estimator"], result.estimate
    if "final_position_error_mm" in est:
        _print_estimator(est, setup.estimator.period)
    else:
        p = estimate.X_PO[-1, :3, 3] * 1e3
        print(f"  final estimate p_PO = [{p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}] mm with "
              f"{int(estimate.diagnostics['num_contacts'][-1])} contacts; no truth in the log; "
              f"{est['contacts_added']} contacts added, {est['contacts_removed']} removed; "
              f"{est['rejected_samples']} samples rejected; step "
              f"{est['step_time_ms_median']:.2f} ms median")
    if args.tum:
        print(f"  TUM trajectory: {write_tum(args.tum, result.log_times, estimate.X_PO)}")
    if args.csv:
        path = write_csv(args.csv, result.log_times, estimate.X_PO, estimate.P_pose,
                         result.link_names, estimate.in_contact, estimate.forces,
                         estimate.force_sigmas)
        print(f"  CSV: {path}")
    log = prepared.log
    truth = log.X_PO_true is not None
    return _finish(args, summary, result.html_path, estimate, result.log_times,
                   result.link_names, log.t if truth else None, log.X_PO_true,
                   f"replay of {args.log.name}: estimate"
                   + (" (solid) and truth (dashed)" if truth else ""))


def _finish(args, summary: dict, html_path, estimate, t, link_names, truth_t, X_PO_true,
            title: str) -> int:
    """What simulate and replay share at the end: recording, plot, summary, live view.
    ``t``: the estimates' times on the log's clock (None: the estimate's own)."""
    if html_path:
        print(f"  recording: {html_path}")
    if args.plot:
        path = plot_run(args.plot, estimate.t if t is None else t, estimate.X_PO,
                        estimate.P_pose,
                        estimate.diagnostics["num_contacts"], estimate.forces, link_names,
                        truth_t=truth_t, X_PO_true=X_PO_true, title=title)
        print(f"  plot: {path}")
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
    print(f"  truth inside the 3σ bands at {100 * est['inside_3sigma_fraction']:.0f} % of the "
          f"steps; {est['replaced_readings']} position readings replaced as stuck")


def _add_view_and_output_options(command) -> None:
    """The options simulate and replay share: the views, the plot, the summary, --quiet."""
    command.add_argument("--meshcat", action="store_true",
                         help="serve a live Meshcat view on 127.0.0.1 and run at real-time rate")
    command.add_argument("--html", type=Path, help="write a self-contained Meshcat recording")
    command.add_argument("--plot", type=Path, help="write the paper-style figure (PNG)")
    command.add_argument("--summary", type=Path, help="write a JSON summary")
    command.add_argument("--quiet", action="store_true", help="no progress bar")


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="drake-inhand",
        description="In-hand object pose estimation from joint positions and torques.")
    commands = parser.add_subparsers(dest="command", required=True)
    sim = commands.add_parser("simulate", help="simulate a grasp scenario")
    sim.add_argument("scenario", help="a scenario name in diagrams/ or a path to a YAML file")
    sim.add_argument("--duration", type=float, default=None, help="sim time (s)")
    sim.add_argument("--seed", type=int, default=0, help="seed of sensor noise and errors")
    _add_view_and_output_options(sim)
    sim.add_argument("--log", type=Path, help="write the native .npz log")
    sim.add_argument("--no-estimator", action="store_true", help="simulate without the estimator")
    sim.add_argument("--estimator-period", type=float, default=None,
                     help="override the estimator's period (s)")
    sim.set_defaults(run=_simulate)
    replay = commands.add_parser(
        "replay", help="run the estimator on a log: native .npz, ROS bag or LCM log")
    replay.add_argument("log", type=Path, help="the log file (or ROS 2 bag directory)")
    model = replay.add_mutually_exclusive_group()
    model.add_argument("--setup", type=Path, help="estimation setup (YAML): hand, object, "
                       "sensors, initial estimate and estimator settings")
    model.add_argument("--scenario", help="take the setup a scenario carries (default: the "
                       "scenario a native log names)")
    source = replay.add_mutually_exclusive_group()
    source.add_argument("--topic", help="ROS bag topic of sensor_msgs/JointState "
                        "(default /joint_states)")
    source.add_argument("--channel", help="LCM channel of lcmt_allegro_status "
                        "(default ALLEGRO_STATUS)")
    replay.add_argument("--joint-map", type=Path,
                        help="YAML map from log joint names (or indices) to model joints")
    replay.add_argument("--torque-kind", choices=TORQUE_KINDS,
                        help="what the log's torques are (default: what a native log records, "
                        "else the setup's sensing.torque_kind)")
    replay.add_argument("--period", type=float, help="override the estimator's period (s)")
    _add_view_and_output_options(replay)
    replay.add_argument("--tum", type=Path, help="write the estimated X_PO in TUM format")
    replay.add_argument("--csv", type=Path, help="write time, pose, sigma and contact forces")
    replay.set_defaults(run=_replay)
    evaluate = commands.add_parser(
        "evaluate", help="every scenario over seeds with the estimator; prints the median table",
        add_help=False)
    evaluate.set_defaults(run=_evaluate)
    bench = commands.add_parser(
        "bench", help="accuracy, consistency, contacts, speed and sensor faults over seeds; "
        "writes bench.json, docs/results.md and the README's table", add_help=False)
    bench.set_defaults(run=_bench)
    return parser


# Subcommands that parse their own arguments.
_PASS_THROUGH = ("evaluate", "bench")


def _evaluate(args) -> int:
    return evaluate_main(args.rest)


def _bench(args) -> int:
    return bench_main(args.rest)


def main(argv: list[str] | None = None) -> int:
    args, rest = make_parser().parse_known_args(argv)
    if args.command not in _PASS_THROUGH and rest:
        make_parser().error(f"unrecognized arguments: {' '.join(rest)}")
    args.rest = rest
    try:
        return args.run(args)
    except (ScenarioError, SetupError, ValueError, FileNotFoundError) as error:
        print(f"drake-inhand {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
