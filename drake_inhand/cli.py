"""The ``drake-inhand`` command line.

``simulate`` and ``replay`` check every argument (argparse types: finite numbers in range,
the seed an int64, ``--log`` ending in ``.npz`` and ``--plot`` in ``.png``: no suffix is
ever added, so the path printed is the path written) and every output path
(``check_output_paths``: not a folder, not another output, not an input, its folder
creatable and writable) before anything is loaded or run. Outputs are written atomically
(``logs/atomic_files``) and all of them before anything is printed on stdout, so a closed
stdout (``| head``) costs no file. Exit statuses: :func:`main`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import threading
from pathlib import Path

from drake_inhand.estimation.estimator_config import TORQUE_KINDS, EstimatorConfig
from drake_inhand.evaluation.bench import main as bench_main
from drake_inhand.evaluation.evaluate import main as evaluate_main
from drake_inhand.evaluation.plots import plot_run
from drake_inhand.logs.atomic_files import check_output_paths, write_text_atomically
from drake_inhand.logs.joint_map import load_joint_map
from drake_inhand.logs.native import MAX_SEED, save_native_log
from drake_inhand.logs.open_log import open_log
from drake_inhand.logs.trajectory_files import write_csv, write_tum
from drake_inhand.model.directives import measured_joint_names
from drake_inhand.model.setup import SetupError, load_setup
from drake_inhand.sim.replay import prepare_log, replay_scenario_name, run_replay
from drake_inhand.sim.scenario import (
    MAX_DURATION,
    ScenarioError,
    estimation_setup,
    load_scenario,
    resolve_scenario_path,
)
from drake_inhand.sim.simulate import run_simulation
from drake_inhand.systems.estimator import joint_input_order
from drake_inhand.systems.visualize import start_meshcat

# Exit statuses besides 0 (success) and 2 (an error, as argparse's).
EXIT_ERROR = 2
# 128 + SIGPIPE: what a shell reports for a tool stopped by a closed pipe (`yes | head`).
EXIT_BROKEN_PIPE = 141
# 128 + SIGINT and 128 + SIGTERM, as if the signal had ended the process.
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143


class _Stdout:
    """What a command prints on stdout. Lines are held (``later``) until the command has
    written its files, then printed (``flush``); a closed stdout (``| head``, ``| true``) is
    noted in ``closed`` and stdout pointed at os.devnull, never raised, so it cannot cost a
    file."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self.closed = False

    def later(self, line: str) -> None:
        self.lines.append(line)

    def now(self, line: str) -> None:
        """Prints ``line`` at once (what the user needs during the run: Meshcat's address)."""
        self._write([line])

    def flush(self) -> None:
        lines, self.lines = self.lines, []
        self._write(lines)

    def _write(self, lines: list[str]) -> None:
        if self.closed:
            return
        try:
            for line in lines:
                print(line)
            sys.stdout.flush()
        except BrokenPipeError:
            self.closed = True
            _point_stdout_at_devnull()


def _point_stdout_at_devnull() -> None:
    """After a BrokenPipeError: what is still buffered, and any later print, goes nowhere
    (else Python's flush at exit raises again). The recipe of Python's signal docs."""
    try:
        descriptor = sys.stdout.fileno()
    except (OSError, ValueError):  # a stdout without a file descriptor: nothing to point
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, descriptor)
    os.close(devnull)


def _simulate(args, out: _Stdout) -> int:
    if args.no_estimator and args.plot:
        raise ValueError("--plot draws the estimate: it needs the estimator "
                         "(leave out --no-estimator)")
    if args.estimator_period is not None:
        _check_period("--estimator-period", args.estimator_period)
    scenario_path = resolve_scenario_path(args.scenario)
    check_output_paths(_outputs(args, "log", "summary", "html", "plot"),
                       {"scenario": scenario_path})
    name, scenario = load_scenario(args.scenario)
    where = str(scenario_path)
    meshcat = start_meshcat() if (args.meshcat or args.html) else None
    if args.meshcat:
        out.now(f"Meshcat: {meshcat.web_url()}")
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
    log = result.log
    truth = summary["truth"]
    out.later(f"{name} (seed {args.seed}): {summary['duration_s']:.2f} s simulated at "
              f"{summary['realtime_factor']:.2f}x real time; "
              f"object held: {summary['object_held']}")
    out.later(f"  true object motion in the palm frame: {truth['displacement_mm']:.1f} mm, "
              f"{truth['rotation_deg']:.1f} deg (range about the main axis "
              f"{truth['rotation_range_deg']:.1f} deg)")
    if "estimator" in summary:
        _print_estimator(out, summary["estimator"], scenario.estimator.period)
    # Each path is held for printing once its file is written (main prints at the end).
    if args.log:
        save_native_log(args.log, log)
        out.later(f"  log: {args.log}")
    _write_shared_outputs(args, out, summary, result.html_path, result.estimate, None,
                          log.contact_link_names, log.t, log.X_PO_true,
                          f"{name}, seed {args.seed}: estimate (solid) and truth (dashed)")
    return _finish(args, out)


def _replay(args, out: _Stdout) -> int:
    if args.period is not None:
        _check_period("--period", args.period)
    inputs = {"log": args.log, "setup": args.setup, "joint map": args.joint_map,
              "scenario": resolve_scenario_path(args.scenario) if args.scenario else None}
    outputs = _outputs(args, "tum", "csv", "summary", "html", "plot")
    check_output_paths(outputs, inputs)
    log = open_log(args.log, topic=args.topic, channel=args.channel,
                   torque_kind=args.torque_kind)
    if args.setup is not None:
        name, where = args.setup.stem, str(args.setup)
        source = setup = load_setup(args.setup)
    else:
        scenario_name, log = replay_scenario_name(log, args.scenario)
        if not scenario_name:
            raise ValueError(f"{args.log}: the log does not name its hand and object; pass "
                             f"--setup FILE (an estimation setup) or --scenario NAME")
        scenario_path = resolve_scenario_path(scenario_name)
        if not args.scenario:  # the scenario the log names is an input too
            check_output_paths(outputs, inputs | {"scenario the log names": scenario_path})
        name, source = load_scenario(scenario_name)
        where = str(scenario_path)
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
                           input_joints=setup.joint_names, period=setup.estimator.period)
    for warning in prepared.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    meshcat = start_meshcat() if (args.meshcat or args.html) else None
    if args.meshcat:
        out.now(f"Meshcat: {meshcat.web_url()}")
    result = run_replay(name, source, prepared, meshcat=meshcat, html=args.html,
                        realtime_rate=1.0 if args.meshcat else 0.0, progress=not args.quiet)
    summary = result.summary()
    estimate = result.estimate
    start, end = prepared.log.time_span
    out.later(f"replayed {prepared.log.num_samples} samples of {args.log} ({end - start:.2f} s "
              f"of log) with {'setup' if args.setup else 'scenario'} {name} at "
              f"{summary['realtime_factor']:.2f}x real time")
    est = summary["estimator"]
    if "final_position_error_mm" in est:
        _print_estimator(out, est, setup.estimator.period)
    else:
        p = estimate.X_PO[-1, :3, 3] * 1e3
        out.later(f"  final estimate p_PO = [{p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}] mm with "
                  f"{int(estimate.diagnostics['num_contacts'][-1])} contacts; no truth in the "
                  f"log; {est['contacts_added']} contacts added, {est['contacts_removed']} "
                  f"removed; {_rejected(est)}; step "
                  f"{est['step_time_ms_median']:.2f} ms median")
    # Each path is held for printing once its file is written (main prints at the end).
    if args.tum:
        write_tum(args.tum, result.log_times, estimate.X_PO)
        out.later(f"  TUM trajectory: {args.tum}")
    if args.csv:
        write_csv(args.csv, result.log_times, estimate.X_PO, estimate.P_pose,
                  result.link_names, estimate.in_contact, estimate.forces,
                  estimate.force_sigmas)
        out.later(f"  CSV: {args.csv}")
    truth = prepared.log.X_PO_true is not None
    _write_shared_outputs(args, out, summary, result.html_path, estimate, result.log_times,
                          result.link_names, prepared.log.t if truth else None,
                          prepared.log.X_PO_true, f"replay of {args.log.name}: estimate"
                          + (" (solid) and truth (dashed)" if truth else ""))
    return _finish(args, out)


def _outputs(args, *options: str) -> dict:
    """The output paths asked for, by option name (``--log``), for check_output_paths."""
    return {f"--{option}": getattr(args, option) for option in options}


def _check_period(option: str, period: float) -> None:
    """The estimator's own range for its period (EstimatorConfig.validate), named by the
    option, before anything is loaded."""
    EstimatorConfig(period=period).validate(option)


def _write_shared_outputs(args, out: _Stdout, summary: dict, html_path, estimate, t,
                          link_names, truth_t, X_PO_true, title: str) -> None:
    """The files simulate and replay share: the recording (written by the run), the plot and
    the summary, each path held in ``out`` once written. ``t``: the estimates' times on the
    log's clock (None: the estimate's own)."""
    if html_path:
        out.later(f"  recording: {html_path}")
    if args.plot:
        plot_run(args.plot, estimate.t if t is None else t, estimate.X_PO, estimate.P_pose,
                 estimate.diagnostics["num_contacts"], estimate.forces, link_names,
                 truth_t=truth_t, X_PO_true=X_PO_true, title=title)
        out.later(f"  plot: {args.plot}")
    if args.summary:
        write_text_atomically(args.summary, json.dumps(summary, indent=2) + "\n")
        out.later(f"  summary: {args.summary}")


def _finish(args, out: _Stdout) -> int:
    """With a live view and a terminal: print, then keep Meshcat serving until Enter."""
    if args.meshcat and sys.stdin.isatty():
        out.flush()
        input("Meshcat is still serving; press Enter to quit. ")
    return 0


def _rejected(est: dict) -> str:
    """The summary's rejected samples, with why the last one was rejected."""
    why = est.get("last_rejected_sample", "")
    return f"{est['rejected_samples']} samples rejected" + (f" (last: {why})" if why else "")


def _print_estimator(out: _Stdout, est: dict, period: float) -> None:
    """The summary's estimator keys against the truth; a log's truth may lack the initial
    estimate (no "no tracking") or the true contacts (no contact scores)."""
    kind = "tilt" if "final_tilt_error_deg" in est else "orientation"
    line = (f"  estimator ({1e3 * period:g} ms period): final error "
            f"{est['final_position_error_mm']:.1f} mm, "
            f"{est['final_orientation_error_deg']:.1f} deg {kind}")
    if "no_tracking_position_error_mm" in est:
        line += (f"; no tracking {est['no_tracking_position_error_mm']:.1f} mm, "
                 f"{est['no_tracking_orientation_error_deg']:.1f} deg")
    out.later(line)
    scores = (f"F1 {est['contact_f1']:.2f} (precision {est['contact_precision']:.2f}, recall "
              f"{est['contact_recall']:.2f}), " if "contact_f1" in est else "")
    nees = (f"; NEES mean {est['nees_mean']:.1f} ({est['nees_dof']} dof)"
            if "nees_mean" in est else "")
    out.later(f"  contacts: {scores}{est['contacts_added']} added, {est['contacts_removed']} "
              f"removed{nees}; step {est['step_time_ms_median']:.2f} ms median; "
              f"{_rejected(est)}")
    if "inside_3sigma_fraction" in est:
        out.later(f"  truth inside the 3σ bands at {100 * est['inside_3sigma_fraction']:.0f} % "
                  f"of the steps; {est['replaced_readings']} position readings replaced as "
                  "stuck")


# --- Arguments: each checked by argparse, before anything is loaded -------------------------


def _seconds(text: str) -> float:
    """A finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(
            f"expected a finite number of seconds > 0, got {text!r}")
    return value


def _duration(text: str) -> float:
    """Seconds in (0, MAX_DURATION], the limit of a scenario's ``duration``."""
    value = _seconds(text)
    if value > MAX_DURATION:
        raise argparse.ArgumentTypeError(
            f"expected at most {MAX_DURATION:g} s (the longest run a scenario may ask for), "
            f"got {text!r}")
    return value


def _seed(text: str) -> int:
    """An integer in [0, MAX_SEED]: the sensors need it non-negative, the log stores int64."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(
            f"expected an integer from 0 to 2**63 - 1 (the log stores it as int64), "
            f"got {text!r}")
    return value


def _file_with_suffix(suffix: str, what: str, case_sensitive: bool):
    """A ``type=`` for an output path that must end in ``suffix``: the path printed is the
    path written, and no suffix is ever added behind the user's back."""
    def parse(text: str) -> Path:
        path = Path(text)
        ending = path.suffix if case_sensitive else path.suffix.lower()
        if ending != suffix:
            raise argparse.ArgumentTypeError(f"expected a file name ending in {suffix} "
                                             f"({what}), got {text!r}")
        return path
    return parse


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error: ``drake-inhand simulate: error: ...`` (no usage
    block; ``--help`` shows it), exit status 2."""

    def error(self, message: str):
        self.exit(EXIT_ERROR, f"{self.prog}: error: {message}\n")


def _add_view_and_output_options(command) -> None:
    """The options simulate and replay share: the views, the plot, the summary, --quiet."""
    command.add_argument("--meshcat", action="store_true",
                         help="serve a live Meshcat view on 127.0.0.1 and run at real-time rate")
    command.add_argument("--html", type=Path, help="write a self-contained Meshcat recording")
    command.add_argument("--plot", type=_file_with_suffix(".png", "a PNG figure", False),
                         help="write the paper-style figure (a .png file)")
    command.add_argument("--summary", type=Path, help="write a JSON summary")
    command.add_argument("--quiet", action="store_true", help="no progress bar")


def make_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="drake-inhand",
        description="In-hand object pose estimation from joint positions and torques.")
    commands = parser.add_subparsers(dest="command", required=True)
    sim = commands.add_parser("simulate", help="simulate a grasp scenario")
    sim.add_argument("scenario", help="a scenario name in diagrams/ or a path to a YAML file")
    sim.add_argument("--duration", type=_duration, default=None,
                     help=f"sim time (s), at most {MAX_DURATION:g}")
    sim.add_argument("--seed", type=_seed, default=0,
                     help="seed of sensor noise and errors, 0 to 2**63 - 1")
    _add_view_and_output_options(sim)
    sim.add_argument("--log", type=_file_with_suffix(".npz", "replay reads native logs by it",
                                                     True),
                     help="write the native log (a .npz file)")
    sim.add_argument("--no-estimator", action="store_true", help="simulate without the estimator")
    sim.add_argument("--estimator-period", type=_seconds, default=None,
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
    replay.add_argument("--period", type=_seconds, help="override the estimator's period (s)")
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


def _evaluate(args, out: _Stdout) -> int:
    return evaluate_main(args.rest)


def _bench(args, out: _Stdout) -> int:
    return bench_main(args.rest)


class _Terminated(SystemExit):
    """Raised by the SIGTERM handler: the command ends as on an exception, so ``finally``
    blocks run and a file being written leaves no temporary behind (atomic_files)."""


def _exit_on_sigterm(signum, frame):
    raise _Terminated(EXIT_TERMINATED)


def main(argv: list[str] | None = None) -> int:
    """Runs one command; returns its exit status.

    0: done. 2 (EXIT_ERROR): bad arguments or input, one line on stderr
    ("drake-inhand CMD: error: ..."), and nothing was run if the error is in an argument or
    an output path. 141 (EXIT_BROKEN_PIPE): stdout was closed (``| head``); every file was
    still written, only printing stopped. 130 on Ctrl-C and 143 on SIGTERM, silently as a
    process the signal ends: each output is then complete or absent, no temporary is left.
    """
    try:
        args, rest = make_parser().parse_known_args(argv)
    except SystemExit as stop:  # argparse: --help (0) or a bad argument (2, one line)
        return stop.code
    if args.command not in _PASS_THROUGH and rest:
        print(f"drake-inhand {args.command}: error: unrecognized arguments: {' '.join(rest)}",
              file=sys.stderr)
        return EXIT_ERROR
    args.rest = rest
    out = _Stdout()
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _exit_on_sigterm) if in_main_thread else None
    try:
        code = args.run(args, out)
    except BrokenPipeError:  # a pass-through command's print
        out.closed = True
        _point_stdout_at_devnull()
        code = EXIT_BROKEN_PIPE
    except KeyboardInterrupt:  # silent, as a process the signal ends
        code = EXIT_INTERRUPTED
    except _Terminated:
        code = EXIT_TERMINATED
    except (ScenarioError, SetupError, ValueError, OSError) as error:
        out.flush()  # what was written before the error
        print(f"drake-inhand {args.command}: error: {error}", file=sys.stderr)
        code = EXIT_ERROR
    finally:
        if in_main_thread:
            signal.signal(signal.SIGTERM, previous)
    out.flush()
    return EXIT_BROKEN_PIPE if out.closed else code


if __name__ == "__main__":
    sys.exit(main())
