"""Where the estimator's step time goes, phase by phase (default: a 1 ms period).

    python -m drake_inhand.evaluation.benchmarks.step_phases --json out/step_phases.json

Per scenario, seed 0 is simulated without the estimator, and its joint log is fed sample by
sample straight to ``InHandFilter.step``: no Drake framework and no physics between two
steps, so this is the filter's own cost, below what ``step_time`` measures in the loop or in
replay. Only the steps that end with at least ``--min-contacts`` contacts count.

- The step's median wall time, from ``--repeats`` untimed passes (their median).
- One more pass with a timer on each phase of the step: its mean time a step, and its share.
  The phases do not overlap. What they leave out of the step is "rest": the sample's checks,
  putting the model at the measured q, keeping the kinematics for the next prediction, and
  the BLAS thread setting around the step. The update's parts are broken out below it:
  building ν, H and R (compiled for the default models, ``measurement_kernel``), the
  correction, and "update: gain and covariance", the Joseph-form update and the gate.
- Across all phases, the time inside the estimator's model of hand and object
  (``EstimatorModel``): the finger kinematics and gravity (compiled, ``hand_kinematics``),
  the link–object distances (compiled, ``convex_distance``; ``link_gap_arrays`` is the flat
  links' gaps of the update), and the surface points of re-anchoring (SceneGraph, on the
  object alone).

The timers wrap this filter's own methods only, and do not change what it computes: the timed
pass ends in the same state as the untimed ones (checked).

With ``--coal``, one more pass records the compiled link–object distance queries of the
counted steps, and ``coal_distances`` answers them again with ours and with coal (GJK/EPA):
µs a step of each on the same queries, and whether their distances agree.
"""

from __future__ import annotations

import copy
import json
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform

from drake_inhand.estimation.filter_state import initial_state
from drake_inhand.estimation.filter_step import InHandFilter
from drake_inhand.evaluation.benchmarks import coal_distances, command_parser
from drake_inhand.evaluation.benchmarks.coal_distances import QueryRecorder, compare
from drake_inhand.evaluation.benchmarks.realtime import machine_info
from drake_inhand.logs.atomic_files import write_text_atomically
from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.sim.scenario import (
    estimation_setup,
    load_scenario,
    scenario_names,
    validate_scenario,
)
from drake_inhand.sim.simulate import run_simulation
from drake_inhand.sim.simulation import initial_pose_covariance

# The step's phases in the order it runs them (InHandFilter methods; none calls another).
PHASES = (
    ("screen", "screen readings"),
    ("predict", "predict: motion model (6)"),
    ("external_torque", "external torque"),
    ("kinematics", "contact kinematics"),
    ("handle_slip", "slip and re-anchoring"),
    ("update", "update (7)-(13)"),
    ("drop_contacts", "drop contacts (25)"),
    ("add_contacts", "detect contacts (21)-(23)"),
)
UPDATE_PARTS = (
    ("measurement", "update: measurement ν, H, R (9), (12)-(13)"),
    ("apply_correction", "update: correction, re-anchoring"),
)
# EstimatorModel methods the filter calls: compiled kinematics, gravity and distances, and
# pydrake's point query on the object alone (nearest_surface_point).
MODEL_CALLS = ("set_configuration", "place_object", "finger_points", "gravity_torques",
               "link_object_distances", "link_gap_arrays", "nearest_surface_point", "R_PL")


class PhaseTimers:
    """Inclusive wall time of named methods of one filter and its model, per counted step."""

    def __init__(self, filter_: InHandFilter):
        self.totals: dict[str, float] = {}
        self.counting = False
        for name, _ in PHASES + UPDATE_PARTS:
            self._wrap(filter_, name, name)
        for attribute in MODEL_CALLS:
            self._wrap(filter_.model, attribute, f"model:{attribute}")

    def _wrap(self, owner, attribute: str, key: str) -> None:
        method = getattr(owner, attribute)

        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return method(*args, **kwargs)
            finally:
                if self.counting:
                    self.totals[key] = self.totals.get(key, 0.0) + time.perf_counter() - start

        # An instance attribute: only this object's calls are timed.
        setattr(owner, attribute, timed)


def run_pass(filter_: InHandFilter, state, log, counted=None,
             timers: PhaseTimers | QueryRecorder | None = None):
    """Steps ``filter_`` through the log; returns the step wall times (s) and contact counts.
    With ``timers`` (anything with a ``counting`` flag), only the steps marked in
    ``counted`` add to their totals."""
    times, contacts = np.empty(len(log.t)), np.empty(len(log.t), dtype=int)
    for k in range(len(log.t)):
        if timers is not None:
            timers.counting = bool(counted[k])
        start = time.perf_counter()
        filter_.step(state, log.t[k], log.q[k], log.v[k], log.tau[k])
        times[k] = time.perf_counter() - start
        contacts[k] = state.num_contacts
    return times, contacts


def scenario_at(name: str, period: float):
    """The scenario ``name`` with the estimator at ``period`` and out of the loop."""
    _, scenario = load_scenario(name)
    scenario = copy.deepcopy(scenario)
    scenario.estimator.enabled = False
    scenario.estimator.period = period
    validate_scenario(scenario, f"{name} (--period {period})")
    return scenario


def measure(name: str, scenario, min_contacts: int, repeats: int,
            duration: float | None, coal: bool = False) -> dict:
    period = scenario.estimator.period
    log = run_simulation(name, scenario, seed=0, duration=duration, progress=False).log
    X_PO_init = RigidTransform(log.X_PO_init)
    P_pose = initial_pose_covariance(scenario)
    model = EstimatorModel(estimation_setup(scenario))
    sensor = scenario.sensor

    def fresh():
        return (InHandFilter(model, scenario.estimator, sensor.sigma_q, sensor.sigma_v,
                             sensor.sigma_tau, sensor.torque_kind),
                initial_state(X_PO_init, P_pose, scenario.estimator))

    medians = []
    for _ in range(repeats):
        filter_, final = fresh()
        times, contacts = run_pass(filter_, final, log)
        counted = contacts >= min_contacts
        if not counted.any():
            raise ValueError(f"{name}: no step ends with at least {min_contacts} contacts")
        medians.append(1e3 * float(np.median(times[counted])))
    filter_, state = fresh()
    timers = PhaseTimers(filter_)
    timed_times, _ = run_pass(filter_, state, log, counted, timers)
    if not (np.array_equal(state.P, final.P) and np.array_equal(state.R_PO, final.R_PO)):
        raise RuntimeError(f"{name}: the timed pass ended in another state than the untimed")
    steps = int(counted.sum())
    distance_queries = None
    if coal:
        filter_, state = fresh()
        recorder = QueryRecorder()
        with recorder.installed():
            run_pass(filter_, state, log, counted, recorder)
        if not (np.array_equal(state.P, final.P) and np.array_equal(state.R_PO, final.R_PO)):
            raise RuntimeError(f"{name}: the recorded pass ended in another state")
        distance_queries = compare(recorder.queries, steps, repeats)
    per_step = {key: 1e6 * total / steps for key, total in timers.totals.items()}
    timed_step = 1e6 * float(timed_times[counted].mean())
    phases = {label: per_step.get(key, 0.0) for key, label in PHASES}
    phases["rest"] = timed_step - sum(phases.values())
    update = {label: per_step.get(key, 0.0) for key, label in UPDATE_PARTS}
    update["update: gain and covariance"] = (per_step.get("update", 0.0)
                                             - sum(update.values()))
    return {
        "scenario": name,
        "period_s": period,
        "min_contacts": min_contacts,
        "steps": steps,
        "contacts_median": float(np.median(contacts[counted])),
        "step_ms_median": float(np.median(medians)),
        "step_ms_run_medians": medians,
        "timed_step_us_mean": timed_step,
        "phases_us": phases,
        "update_parts_us": update,
        "model_calls_us": {attribute: per_step.get(f"model:{attribute}", 0.0)
                           for attribute in MODEL_CALLS},
        **({"distance_queries": distance_queries} if coal else {}),
    }


def format_result(r: dict) -> str:
    total = r["timed_step_us_mean"]
    lines = [f"{r['scenario']}: {r['steps']} steps with >= {r['min_contacts']} contacts "
             f"(median {r['contacts_median']:g}); median step {r['step_ms_median']:.3f} ms "
             f"(runs: {', '.join(f'{m:.3f}' for m in r['step_ms_run_medians'])}); "
             f"timed pass {total / 1e3:.3f} ms a step on average",
             f"  {'phase':<40} {'µs/step':>8} {'share':>7}"]
    model = r["model_calls_us"]
    rows = (list(r["phases_us"].items()) + list(r["update_parts_us"].items())
            + [("in EstimatorModel, all phases", sum(model.values()))]
            + [(f"  {attribute}", value) for attribute, value in model.items()])
    for label, value in rows:
        lines.append(f"  {label:<40} {value:>8.1f} {100 * value / total:>6.1f} %")
    if "distance_queries" in r:
        c = r["distance_queries"]
        lines += [
            f"  distance queries, the same {c['queries']} replayed "
            f"({c['pairs_asked_per_step']:.1f} pairs asked a step):",
            f"    convex_distance {c['ours_us_per_step']:>8.1f} µs/step",
            f"    coal {c['coal_version']:<10} {c['coal_us_per_step']:>8.1f} µs/step "
            f"({c['coal_pairs_computed_per_step']:.1f} pairs computed a step)",
            f"    coal's calls alone {c['coal_calls_only_us_per_step']:>5.1f} µs/step "
            f"(pairs and poses prepared beforehand)",
            f"    {c['groups_compared']} answers compared: max |Δd| "
            f"{c['max_abs_difference_m']:.2g} m, {c['num_disagreements']} beyond "
            f"{c['agreement_m']:g} m ({c['groups_skipped_failed']} left out: ours failed)"]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = command_parser("drake_inhand.evaluation.benchmarks.step_phases", __doc__)
    parser.add_argument("--scenarios", nargs="+", default=["fingertip_grasp", "power_grasp"],
                        choices=scenario_names())
    parser.add_argument("--period", type=float, default=0.001)
    parser.add_argument("--min-contacts", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3, help="untimed passes (default 3)")
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated seconds (default: the scenario's)")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--coal", action="store_true",
                        help="also answer the distance queries with coal and compare")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be at least 1, got {args.repeats}")
    if args.min_contacts < 0:
        parser.error(f"--min-contacts must be non-negative, got {args.min_contacts}")
    if args.duration is not None and args.duration <= 0:
        parser.error(f"--duration must be positive, got {args.duration}")
    if args.coal and coal_distances.coal is None:
        parser.error("--coal needs the coal package: pip install coal (or the [dev] extra)")
    try:
        scenarios = {name: scenario_at(name, args.period) for name in args.scenarios}
    except ValueError as error:
        parser.error(str(error))
    try:
        results = [measure(name, scenario, args.min_contacts, args.repeats, args.duration,
                           args.coal)
                   for name, scenario in scenarios.items()]
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"estimator at {1e3 * args.period:g} ms, fed the log of seed 0 directly "
          "(no Drake framework, no physics between the steps)")
    for r in results:
        print(format_result(r))
    if args.json:
        write_text_atomically(args.json, json.dumps(
            {"machine": machine_info(), "results": results}, indent=2) + "\n")
        print(f"numbers: {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
