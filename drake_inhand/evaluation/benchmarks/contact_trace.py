"""The filter's contacts step by step, beside its pose error in the true object frame O: which
anchor and normal moved the estimate where no contact should tell it anything.

    python -m drake_inhand.evaluation.benchmarks.contact_trace --scenario inhand_rotation --seed 4 \
        --start 2.4 --end 3.1

One seeded run (as ``drake-inhand evaluate`` runs it) with the estimator in the loop; its
logged samples are then fed again, at the estimator's own stamps, to a fresh
``InHandFilter``, which must end where the loop's estimator did (checked to 1e-9). Per step
from ``--start`` to ``--end`` (s): the pose error along and about x_O, y_O, z_O and the
filter's 1σ there (mm, degrees), and per held contact its link, its anchor p_OCo (mm) and
normal n_O in O, and its normal force (N); the contacts added and removed at the step,
with the removal's reason. ``--fault`` runs one of the bench's sensor fault cases
(``bench_cases.FAULT_CASES``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform

from drake_inhand.estimation.filter_state import initial_state
from drake_inhand.estimation.filter_step import InHandFilter
from drake_inhand.estimation.metrics import object_frame_errors
from drake_inhand.evaluation.bench_cases import FAULT_CASES
from drake_inhand.evaluation.benchmarks import command_parser
from drake_inhand.evaluation.evaluate import RunJob, job_scenario
from drake_inhand.logs.atomic_files import write_text_atomically
from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.sim.scenario import estimation_setup, scenario_names
from drake_inhand.sim.simulate import run_simulation
from drake_inhand.sim.simulation import initial_pose_covariance

# The replayed filter must end within this of the loop's pose (m, and rotation-matrix
# entries): the same samples through the same code.
REPLAY_TOLERANCE = 1e-9


def trace(job: RunJob, start: float, end: float) -> list[dict]:
    """The rows of the steps stamped in [start, end] (s) of ``job``'s run."""
    scenario = job_scenario(job)
    result = run_simulation(job.scenario, scenario, seed=job.seed, duration=job.duration,
                            progress=False)
    log, estimate = result.log, result.estimate
    model = EstimatorModel(estimation_setup(scenario))
    columns = [log.joint_names.index(name) for name in model.joint_names]
    filter_ = InHandFilter(model, scenario.estimator, scenario.sensor.sigma_q,
                           scenario.sensor.sigma_v, scenario.sensor.sigma_tau, log.torque_kind)
    state = initial_state(RigidTransform(log.X_PO_init), initial_pose_covariance(scenario),
                          scenario.estimator)
    rows = []
    for t in estimate.t:
        k = int(np.searchsorted(log.t, t))
        filter_.step(state, log.t[k], log.q[k, columns], log.v[k, columns],
                     log.tau[k, columns])
        if not start <= t <= end:
            continue
        rows.append({
            "t": float(t),
            **object_frame_errors(log.X_PO_true[k], state.X_PO.GetAsMatrix4(), state.P[:6, :6]),
            "contacts": [{"link": model.link_names[c.link], "p_OCo_mm": (1e3 * c.p_OCo).tolist(),
                          "n_O": np.asarray(c.n_O).tolist(), "force_N": float(c.force)}
                         for c in state.contacts],
            "events": [{"kind": e.kind, "link": e.link, "weight": e.weight, "reason": e.reason}
                       for e in state.recent_events if e.time == t],
        })
    final = estimate.X_PO[-1]
    if not np.allclose(state.X_PO.GetAsMatrix4(), final, rtol=0.0, atol=REPLAY_TOLERANCE):
        raise RuntimeError(f"{job.scenario} seed {job.seed}: the replayed filter ended "
                           "elsewhere than the loop's estimator")
    return rows


def format_row(row: dict) -> str:
    error, sigma = row["position_error_O_mm"], row["position_sigma_O_mm"]
    turn, turn_sigma = row["rotation_error_O_deg"], row["rotation_sigma_O_deg"]
    head = (f"t={row['t']:.3f} s  error along O (mm) {error[0]:+6.1f} {error[1]:+6.1f} "
            f"{error[2]:+6.1f}  1σ {sigma[0]:4.1f} {sigma[1]:4.1f} {sigma[2]:4.1f}  "
            f"about O (°) {turn[0]:+5.1f} {turn[1]:+5.1f} {turn[2]:+5.1f}  1σ "
            f"{turn_sigma[0]:4.1f} {turn_sigma[1]:4.1f} {turn_sigma[2]:4.1f}")
    lines = [head]
    for e in row["events"]:
        lines.append(f"    {e['kind']} {e['link']} (weight {e['weight']:.1f} N/√m"
                     + (f", {e['reason']})" if e["reason"] else ")"))
    for c in row["contacts"]:
        p, n = c["p_OCo_mm"], c["n_O"]
        lines.append(f"    {c['link']:<14} p_OCo ({p[0]:+6.1f}, {p[1]:+6.1f}, {p[2]:+6.1f}) mm"
                     f"  n_O ({n[0]:+.2f}, {n[1]:+.2f}, {n[2]:+.2f})  f {c['force_N']:.2f} N")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = command_parser("drake_inhand.evaluation.benchmarks.contact_trace", __doc__)
    parser.add_argument("--scenario", required=True, choices=scenario_names())
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--start", type=float, default=0.0, help="first stamp shown (s)")
    parser.add_argument("--end", type=float, default=np.inf, help="last stamp shown (s)")
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated seconds (default: the scenario's)")
    parser.add_argument("--exact-start", action="store_true",
                        help="start the estimate at the true pose")
    parser.add_argument("--fault", default="clean", choices=sorted(FAULT_CASES),
                        help="one of the bench's sensor fault cases (default: clean)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    if not args.start <= args.end:
        parser.error(f"--start ({args.start}) must not be after --end ({args.end})")
    if args.duration is not None and args.duration <= 0:
        parser.error(f"--duration must be positive, got {args.duration}")
    job = RunJob(args.scenario, args.seed, duration=args.duration,
                 exact_start=args.exact_start, faults=FAULT_CASES[args.fault][1],
                 label=args.fault)
    rows = trace(job, args.start, args.end)
    if not rows:
        print(f"{args.scenario} seed {args.seed}: no estimator step in "
              f"[{args.start}, {args.end}] s", file=sys.stderr)
        return 2
    for row in rows:
        print(format_row(row))
    if args.json:
        write_text_atomically(args.json, json.dumps({
            "scenario": args.scenario, "seed": args.seed, "fault": args.fault,
            "exact_start": args.exact_start, "rows": rows}, indent=1))
        print(f"numbers: {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
