"""What the true contacts can observe of the object's pose at the end of each run, beside
the EKF's final error, per axis of the object frame O.

    python -m drake_inhand.evaluation.benchmarks.observability --seeds 0-9 \
        --json out/observability.json

Each seeded run (as ``drake-inhand evaluate`` runs it) ends with the object where the
simulator left it. At that instant the contacts the simulator reports are taken from the
model's signed-distance query at the true pose, and each one's gap is given its physical
error (the contact model's first estimate, before the calibration's factor, and the joint
sensors' noise), as is each level edge of a box link (``edge_alignment``). Added to the
vision prior, their information gives the 1σ left along and about each axis of O
(drake_inhand/estimation/observability.py): what one look at the true contacts can tell. It
is no bound on a filter, which also has the motion and many looks; but where the 1σ stays at
the vision σ, no contact observes the direction at all, and a filter can only keep the
vision estimate there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform

from drake_inhand.estimation.observability import one_look_sigmas, true_contacts
from drake_inhand.evaluation.benchmarks import command_parser
from drake_inhand.evaluation.evaluate import (
    RunJob,
    estimator_overrides,
    job_scenario,
    parse_seeds,
    run_all,
    write_medians_and_runs,
)
from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.sim.scenario import estimation_setup, scenario_names
from drake_inhand.sim.simulate import run_simulation
from drake_inhand.sim.simulation import initial_pose_covariance

# Share of the vision prior's σ the contacts must remove for a direction to count as
# observed: a σ left above 80 % of the prior's is the vision estimate, kept.
OBSERVED_SHARE = 0.2
SIGMA_KEYS = ("one_look_position_sigma_O_mm", "one_look_rotation_sigma_O_deg",
              "prior_position_sigma_O_mm", "prior_rotation_sigma_O_deg",
              "position_sigma_removed", "rotation_sigma_removed")
ERROR_KEYS = ("final_position_error_O_mm", "final_rotation_error_O_deg",
              "no_tracking_position_error_O_mm", "no_tracking_rotation_error_O_deg")


def analyse(job: RunJob) -> dict:
    """One run with the estimator, and what its true contacts at the end observe."""
    scenario = job_scenario(job)
    result = run_simulation(job.scenario, scenario, seed=job.seed, duration=job.duration,
                            progress=False)
    log = result.log
    model = EstimatorModel(estimation_setup(scenario))
    columns = [log.joint_names.index(name) for name in model.joint_names]
    touching = [model.link_names.index(name)
                for name, on in zip(log.contact_link_names, log.in_contact[-1], strict=True) if on]
    X_PO = RigidTransform(log.X_PO_true[-1])
    snapshot = true_contacts(model, log.q[-1][columns], X_PO, touching,
                             config=scenario.estimator)
    look = one_look_sigmas(snapshot, X_PO, initial_pose_covariance(scenario),
                           scenario.estimator, scenario.sensor.sigma_q, model.link_spheres)
    estimator = result.summary()["estimator"]
    return {"scenario": job.scenario, "seed": job.seed, **look,
            "contact_links": [model.link_names[link] for link in snapshot.links],
            **{key: estimator[key] for key in ERROR_KEYS}}


def medians(runs: list[dict]) -> dict:
    """Per scenario: medians over the runs of the 1σ's and of the |errors| per axis."""
    table = {}
    for name in dict.fromkeys(run["scenario"] for run in runs):
        mine = [run for run in runs if run["scenario"] == name]
        row = {key: np.median([run[key] for run in mine], axis=0).tolist() for key in SIGMA_KEYS}
        row |= {key: np.median(np.abs([run[key] for run in mine]), axis=0).tolist()
                for key in ERROR_KEYS}
        row["contacts"] = float(np.median([run["contacts"] for run in mine]))
        table[name] = row
    return table


def format_table(table: dict) -> str:
    """Per scenario and axis: vision σ, with the contacts, share removed, EKF and no
    tracking |error| (medians)."""
    lines = ["| scenario | axis | vision 1σ | with the contacts | observed | EKF | no tracking |",
             "|---|---|---|---|---|---|---|"]
    for name, row in table.items():
        for kind, unit, label in (("position", "mm", "along"), ("rotation", "deg", "about")):
            look = row[f"one_look_{kind}_sigma_O_{unit}"]
            prior = row[f"prior_{kind}_sigma_O_{unit}"]
            removed = row[f"{kind}_sigma_removed"]
            ekf = row[f"final_{kind}_error_O_{unit}"]
            still = row[f"no_tracking_{kind}_error_O_{unit}"]
            symbol = "mm" if unit == "mm" else "°"
            for axis in range(3):
                observed = "yes" if removed[axis] >= OBSERVED_SHARE else "no"
                lines.append(
                    f"| {name} | {label} {'xyz'[axis]}_O | {prior[axis]:.1f} {symbol} "
                    f"| {look[axis]:.1f} {symbol} | {observed} ({100 * removed[axis]:.0f} %) "
                    f"| {ekf[axis]:.1f} {symbol} | {still[axis]:.1f} {symbol} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = command_parser("drake_inhand.evaluation.benchmarks.observability", __doc__)
    parser.add_argument("--scenarios", nargs="*", default=None, help="default: all")
    parser.add_argument("--seeds", default="0-9")
    parser.add_argument("--jobs", type=int, default=None, help="processes (default: cores)")
    parser.add_argument("--json", type=Path, default=None, help="write runs and medians")
    parser.add_argument("--estimator", action="append", default=[], metavar="FIELD=VALUE",
                        help="set an estimator setting in every scenario (e.g. "
                        "edge_alignment=false); repeatable")
    args = parser.parse_args(argv)
    names = args.scenarios or scenario_names()
    try:
        seeds = parse_seeds(args.seeds)
        overrides = estimator_overrides(args.estimator, names, parser.prog)
    except ValueError as error:  # ScenarioError too
        parser.error(str(error))
    runs = run_all([RunJob(name, seed, estimator_overrides=overrides)
                    for name in names for seed in seeds],
                   processes=args.jobs, desc="observability", work=analyse)
    table = medians(runs)
    print(f"Medians over seeds {args.seeds}: the 1σ the vision prior and the true contacts at "
          f"the end leave per axis of O; 'observed' when the contacts remove at least "
          f"{100 * OBSERVED_SHARE:.0f} % of the vision σ.")
    print(format_table(table))
    if args.json:
        write_medians_and_runs(args.json, table, runs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
