"""Replay speed on a long log: ``python -m drake_inhand.evaluation.benchmarks.replay``.

Builds ``--minutes`` (default 10) of joint data at the scenario's sensor rate (1 kHz): the
scenario's grasp, simulated with ideal sensors, then the final held state, with the
scenario's sensor model (noise, bias and quantisation; not its faults)
(``sensors.corrupt``, draw k for sample k) on every sample. Writes it as a native log and,
with ``--formats``, as a ROS 2 bag (mcap), a ROS 1 bag and an LCM log; then times, per
format, the import and the replay through the diagram (LogReplaySource -> estimator) at the
scenario's estimator period (``--period`` to change it). Prints a table, writes JSON with
``--json``, and exits with 1 if a replay is slower than real time.
"""

from __future__ import annotations

import copy
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from drake_inhand.evaluation.benchmarks import command_parser
from drake_inhand.evaluation.benchmarks.realtime import machine_info
from drake_inhand.logs import writers
from drake_inhand.logs.atomic_files import write_text_atomically
from drake_inhand.logs.native import NativeLog, save_native_log
from drake_inhand.logs.open_log import open_log
from drake_inhand.model.directives import measured_joint_names
from drake_inhand.sim.replay import prepare_log, run_replay
from drake_inhand.sim.scenario import load_scenario
from drake_inhand.sim.simulate import run_simulation
from drake_inhand.systems.sensors import (
    JointSensorConfig,
    corrupt,
    per_joint_vector,
    standard_normal_draws,
)

FORMATS = ("native", "ros2", "ros1", "lcm")


def long_log(name: str, minutes: float, seed: int = 0) -> NativeLog:
    """The grasp (noiseless simulation) held for ``minutes`` in all, with sensor noise."""
    _, scenario = load_scenario(name)
    clean = copy.deepcopy(scenario)
    # The true signals: corrupt() below adds the noise, bias and quantisation once.
    clean.sensor = JointSensorConfig(rate_hz=scenario.sensor.rate_hz,
                                     sigma_q=0.0, sigma_v=0.0, sigma_tau=0.0,
                                     torque_kind=scenario.sensor.torque_kind)
    clean.estimator.enabled = False
    grasp = run_simulation(name, clean, seed=seed, progress=False).log
    rate = scenario.sensor.rate_hz
    n = int(round(minutes * 60.0 * rate)) + 1
    hold = np.arange(grasp.num_samples, n)

    def extended(array):
        return np.concatenate([array, np.repeat(array[-1:], len(hold), axis=0)])

    truth = {key: extended(getattr(grasp, key)) for key in ("q", "v", "tau")}
    sensor, m = scenario.sensor, grasp.num_joints
    bias_q = per_joint_vector(sensor.bias_q, m)
    bias_tau = per_joint_vector(sensor.bias_tau, m)
    measured = {key: np.empty_like(value) for key, value in truth.items()}
    for k in range(n):
        draws = standard_normal_draws(seed, k, m)
        measured["q"][k] = corrupt(truth["q"][k], bias_q, sensor.sigma_q, sensor.quantum_q,
                                   draws[0])
        measured["v"][k] = corrupt(truth["v"][k], 0.0, sensor.sigma_v, 0.0, draws[1])
        measured["tau"][k] = corrupt(truth["tau"][k], bias_tau, sensor.sigma_tau,
                                     sensor.quantum_tau, draws[2])
    return NativeLog(t=np.arange(n) / rate, joint_names=grasp.joint_names, **measured,
                     torque_kind=grasp.torque_kind, X_PO_true=extended(grasp.X_PO_true),
                     X_PO_init=scenario.object.X_PO.GetDeterministicValue().GetAsMatrix4(),
                     contact_link_names=grasp.contact_link_names,
                     in_contact=extended(grasp.in_contact), scenario=name, seed=seed)


def write(log: NativeLog, kind: str, directory: Path) -> Path:
    path = directory / {"native": "long.npz", "ros2": "long_ros2", "ros1": "long.bag",
                        "lcm": "long.lcm"}[kind]
    if kind == "native":
        save_native_log(path, log)
    elif kind == "lcm":
        writers.write_allegro_lcm_log(path, log.t, log.q, log.v, log.tau)
    else:
        messages = writers.joint_state_messages(log.t, log.joint_names, log.q, log.v, log.tau)
        if kind == "ros2":
            writers.write_ros2_bag(path, messages)
        else:
            writers.write_ros1_bag(path, messages)
    return path


def measure(name: str, kind: str, path: Path, period: float | None) -> dict:
    _, scenario = load_scenario(name)
    if period is not None:
        scenario.estimator.period = period
    start = time.perf_counter()
    log = open_log(path)
    import_s = time.perf_counter() - start
    prepared = prepare_log(log, log.joint_names if kind == "native" else _model_joints(scenario))
    result = run_replay(name, scenario, prepared, progress=False)
    estimator = result.summary()["estimator"]
    return {
        "format": kind,
        "samples": log.num_samples,
        "log_s": result.duration_s,
        "estimator_period_s": scenario.estimator.period,
        "estimator_steps": len(result.estimate.t),
        "import_wall_s": import_s,
        "replay_wall_s": result.wall_time_s,
        "replay_realtime_factor": result.realtime_factor,
        "import_and_replay_realtime_factor": result.duration_s / (import_s + result.wall_time_s),
        "step_time_ms_median": estimator["step_time_ms_median"],
        "contacts_at_end": int(result.estimate.diagnostics["num_contacts"][-1]),
        "rejected_samples": estimator["rejected_samples"],
    }


def _model_joints(scenario) -> list[str]:
    return measured_joint_names(scenario.hand.model, scenario.hand.palm_body)


def main(argv=None) -> int:
    parser = command_parser("drake_inhand.evaluation.benchmarks.replay", __doc__)
    parser.add_argument("--scenario", default="power_grasp")
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--period", type=float, help="estimator period (s); default: scenario")
    parser.add_argument("--formats", nargs="+", choices=FORMATS, default=["native"])
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    log = long_log(args.scenario, args.minutes)
    results = []
    with tempfile.TemporaryDirectory(prefix="drake_inhand_replay_") as directory:
        for kind in args.formats:
            path = write(log, kind, Path(directory))
            results.append(measure(args.scenario, kind, path, args.period))
    rate = (log.num_samples - 1) / (log.t[-1] - log.t[0])
    print(f"{args.scenario}: {args.minutes:g} min of {log.num_samples} samples at "
          f"{rate:g} Hz")
    print(f"{'format':<7} | {'period ms':>9} | {'steps':>6} | {'import s':>8} | "
          f"{'replay s':>8} | {'RTF replay':>10} | {'RTF import+replay':>17} | step ms")
    for r in results:
        print(f"{r['format']:<7} | {1e3 * r['estimator_period_s']:>9g} | "
              f"{r['estimator_steps']:>6} | {r['import_wall_s']:>8.1f} | "
              f"{r['replay_wall_s']:>8.1f} | {r['replay_realtime_factor']:>10.1f} | "
              f"{r['import_and_replay_realtime_factor']:>17.1f} | "
              f"{r['step_time_ms_median']:.3f}")
    if args.json:
        write_text_atomically(args.json, json.dumps({
            "machine": machine_info(), "scenario": args.scenario, "minutes": args.minutes,
            "results": results}, indent=2) + "\n")
        print(f"numbers: {args.json}")
    slow = [r["format"] for r in results if r["import_and_replay_realtime_factor"] < 1.0]
    if slow:
        print(f"slower than real time (import + replay): {slow}", file=sys.stderr)
    return 1 if slow else 0


if __name__ == "__main__":
    raise SystemExit(main())
