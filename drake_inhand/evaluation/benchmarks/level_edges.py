"""How level the simulator holds each box link that touches a flat face of the object: the
evidence behind the estimator's level-edge rows (``drake_inhand/estimation/edge_alignment.py``).

    python -m drake_inhand.evaluation.benchmarks.level_edges --seeds 0-3 --json out/level_edges.json

``--contact-model`` simulates with another contact model than the scenario's: the rows'
premise was measured with point contact, and compliant contact need not keep it.

Each seed is simulated without the estimator. At every step from ``--after`` (s) on, each box
link the simulator has touching the object is taken at the logged joint angles (with the
sensor's noise) and the true object pose: the face under it is the object face whose normal
is nearest its signed-distance normal (``edge_alignment.face_normal``), and each of the
link box's three axes makes an angle with that face's plane. The most level axis is the
edge the filter holds level; the next one says how far the others stand off. A scenario
whose object is not made of boxes has no flat faces to report.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform

from drake_inhand.estimation import edge_alignment
from drake_inhand.evaluation.benchmarks import command_parser
from drake_inhand.evaluation.evaluate import (
    RunJob,
    job_scenario,
    parse_seeds,
    run_all,
    simulated_with,
)
from drake_inhand.logs.atomic_files import write_text_atomically
from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.sim.scenario import CONTACT_MODELS, estimation_setup, scenario_names
from drake_inhand.sim.simulate import run_simulation

# The brush grasps: the scenarios whose object is made of boxes.
DEFAULT_SCENARIOS = ("fingertip_grasp", "inhand_rotation")


def link_angles(job: RunJob, after: float) -> dict:
    """Per touching box link: (steps, 3) angles (deg) of its box axes to the face plane,
    sorted, from ``after`` on."""
    scenario = copy.deepcopy(job_scenario(job))
    scenario.estimator.enabled = False
    log = run_simulation(job.scenario, scenario, seed=job.seed, progress=False).log
    model = EstimatorModel(estimation_setup(scenario))
    if not model.object_faces_flat:
        return {}
    columns = [log.joint_names.index(name) for name in model.joint_names]
    boxes = {name: model.link_names.index(name) for name in log.contact_link_names
             if name in model.link_names and model.link_names.index(name) in model.link_boxes}
    angles: dict[str, list] = {name: [] for name in boxes}
    for k in np.flatnonzero(np.asarray(log.t) >= after).tolist():
        touching = [name for name, on in zip(log.contact_link_names, log.in_contact[k],
                                             strict=True) if on and name in boxes]
        if not touching:
            continue
        X_PO = RigidTransform(log.X_PO_true[k])
        R_PO = X_PO.rotation().matrix()
        model.set_configuration(log.q[k][columns], X_PO)
        for name, gap in zip(touching, model.link_gaps([boxes[n] for n in touching]),
                             strict=True):
            found = edge_alignment.link_face(model, boxes[name], R_PO.T @ gap.n_P)
            if found is None:
                continue  # on an edge of the object
            n_O, U_PG = found
            sines = np.clip(np.abs((R_PO @ n_O) @ U_PG), 0.0, 1.0)
            angles[name].append(np.sort(np.degrees(np.arcsin(sines))))
    return {name: np.array(rows) for name, rows in angles.items() if rows}


def analyse(job_and_after) -> dict:
    job, after = job_and_after
    return {"scenario": job.scenario, "seed": job.seed,
            "links": {name: rows.tolist() for name, rows in link_angles(job, after).items()}}


def table(runs: list[dict]) -> list[dict]:
    """Per scenario and link, over every run's steps: the most level axis's median, 95th
    percentile and largest angle, the next axis's smallest (deg)."""
    rows = []
    for name in dict.fromkeys(run["scenario"] for run in runs):
        links: dict[str, list] = {}
        for run in (r for r in runs if r["scenario"] == name):
            for link, angles in run["links"].items():
                links.setdefault(link, []).extend(angles)
        for link, angles in links.items():
            a = np.array(angles)
            rows.append({"scenario": name, "link": link, "steps": len(a),
                         "level_median_deg": float(np.median(a[:, 0])),
                         "level_p95_deg": float(np.percentile(a[:, 0], 95)),
                         "level_max_deg": float(a[:, 0].max()),
                         "next_min_deg": float(a[:, 1].min())})
    return rows


def format_table(rows: list[dict]) -> str:
    lines = ["| scenario | link | steps | most level axis: median, p95, max | next axis: min |",
             "|---|---|---|---|---|"]
    lines += [f"| {r['scenario']} | {r['link']} | {r['steps']} | {r['level_median_deg']:.2f}°, "
              f"{r['level_p95_deg']:.2f}°, {r['level_max_deg']:.2f}° | {r['next_min_deg']:.1f}° |"
              for r in rows]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = command_parser("drake_inhand.evaluation.benchmarks.level_edges", __doc__)
    parser.add_argument("--scenarios", nargs="*", default=list(DEFAULT_SCENARIOS),
                        help=f"default: {' '.join(DEFAULT_SCENARIOS)}")
    parser.add_argument("--seeds", default="0-3")
    parser.add_argument("--after", type=float, default=0.8,
                        help="from this time on (s): the grasps have closed")
    parser.add_argument("--contact-model", choices=CONTACT_MODELS, default="",
                        help="the simulator's contact model (default: the scenario's)")
    parser.add_argument("--jobs", type=int, default=None, help="processes (default: cores)")
    parser.add_argument("--json", type=Path, default=None, help="write the table and runs")
    args = parser.parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
        for name in args.scenarios:
            if name not in scenario_names():
                raise ValueError(f"--scenarios: unknown scenario '{name}'; expected one of "
                                 f"{', '.join(scenario_names())}")
    except ValueError as error:
        parser.error(str(error))
    runs = run_all([(RunJob(name, seed, contact_model=args.contact_model), args.after)
                    for name in args.scenarios for seed in seeds],
                   processes=args.jobs, desc="level edges", work=analyse)
    rows = table(runs)
    print(f"Box links touching a flat face, seeds {args.seeds}, from {args.after} s: the angle "
          "of each box axis to the face's plane (true pose, logged joint angles)"
          f"{simulated_with(args.contact_model)}.")
    print(format_table(rows))
    if args.json:
        write_text_atomically(args.json, json.dumps({"table": rows, "runs": runs}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
