"""The simulator's own contacts between the hand and the object: how deep each link sits in
the object, the force it carries and the normal, beside the estimator's model of the same
geometry at the simulator's true configuration.

    python -m drake_inhand.evaluation.benchmarks.sim_contacts --scenario fingertip_grasp \
        --times 1 2 2.5

The estimator's models hold a touching link on the object's surface (gap 0); a simulated
contact is compliant, and where a link sinks into the object by millimetres, that depth is an
error of the model the filter cannot see. The simulated motion does not depend on the seed
(the seed draws the sensor noise and the vision error), so one run stands for all. Point
contact only: a hydroelastic contact has a surface, not a depth.

Per time (s) and per link touching the object: the point pair's depth (mm), the estimator
model's signed distance between that link and the object at the simulator's joint angles and
object pose (mm, negative inside: −depth where the two geometries agree), the normal and
tangential force (N), the separation speed along the normal (mm/s) and the object's outward
normal in O, and the contact point C (the pair's midpoint) in O (mm).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator

from drake_inhand.evaluation.benchmarks import command_parser
from drake_inhand.logs.atomic_files import write_text_atomically
from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.sim.scenario import estimation_setup, load_scenario, scenario_names
from drake_inhand.sim.simulation import HAND, build_simulation


def sample(name: str, times: list[float]) -> list[dict]:
    """The simulator's hand–object point contacts at each of ``times`` (s, increasing)."""
    _, scenario = load_scenario(name)
    if scenario.plant_config.contact_model != "point":
        raise ValueError(f"sim_contacts: {name} simulates {scenario.plant_config.contact_model} "
                         "contact; only point contact has a depth")
    sim = build_simulation(scenario, with_estimator=False)
    plant = sim.plant
    model = EstimatorModel(estimation_setup(scenario))
    simulator = Simulator(sim.diagram)
    simulator.Initialize()
    context = plant.GetMyContextFromRoot(simulator.get_context())
    hand = plant.GetModelInstanceByName(HAND)
    palm = plant.GetBodyByName(scenario.hand.palm_body, hand)
    joints = [plant.GetJointByName(joint, hand) for joint in model.joint_names]
    object_index = sim.object_body.index()
    rows = []
    for t in times:
        simulator.AdvanceTo(t)
        X_WO = plant.EvalBodyPoseInWorld(context, sim.object_body)
        X_PO = plant.EvalBodyPoseInWorld(context, palm).inverse() @ X_WO
        model.set_configuration(np.array([j.get_angle(context) for j in joints]), X_PO)
        results = plant.get_contact_results_output_port().Eval(context)
        contacts = []
        for k in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(k)
            bodies = (info.bodyA_index(), info.bodyB_index())
            if object_index not in bodies:
                continue
            link = plant.get_body(bodies[1] if bodies[0] == object_index else bodies[0]).name()
            pair = info.point_pair()
            # nhat_BA_W points from B into A: out of the object when the object is B.
            n_W = pair.nhat_BA_W if bodies[1] == object_index else -pair.nhat_BA_W
            f_W = info.contact_force()  # on B
            normal = abs(float(f_W @ n_W))
            gap = model.link_gaps([sim.link_names.index(link)])[0].distance
            contacts.append({
                "link": link, "depth_mm": 1e3 * pair.depth, "model_gap_mm": 1e3 * gap,
                "normal_force_N": normal,
                "tangential_force_N": float(np.linalg.norm(f_W - (f_W @ n_W) * n_W)),
                "separation_speed_mm_s": 1e3 * info.separation_speed(),
                "p_OC_mm": (1e3 * (X_WO.inverse() @ info.contact_point())).tolist(),
                "n_O": (X_WO.rotation().inverse() @ n_W).tolist()})
        rows.append({"t": float(t), "contacts": sorted(contacts, key=lambda c: c["link"])})
    return rows


def format_rows(rows: list[dict]) -> str:
    lines = ["| t (s) | link | depth (mm) | model gap (mm) | f_n (N) | |f_t| (N) "
             "| separation speed (mm/s) | p_OC (mm) | n_O |",
             "|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        for c in row["contacts"]:
            n, p = c["n_O"], c["p_OC_mm"]
            lines.append(f"| {row['t']:.3f} | {c['link']} | {c['depth_mm']:.2f} | "
                         f"{c['model_gap_mm']:+.2f} | {c['normal_force_N']:.2f} | "
                         f"{c['tangential_force_N']:.2f} | {c['separation_speed_mm_s']:+.1f} | "
                         f"({p[0]:+.1f}, {p[1]:+.1f}, {p[2]:+.1f}) | "
                         f"({n[0]:+.2f}, {n[1]:+.2f}, {n[2]:+.2f}) |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = command_parser("drake_inhand.evaluation.benchmarks.sim_contacts", __doc__)
    parser.add_argument("--scenario", required=True, choices=scenario_names())
    parser.add_argument("--times", type=float, nargs="+", required=True,
                        help="simulated times (s), increasing")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    if args.times[0] <= 0 or np.any(np.diff(args.times) <= 0):
        parser.error(f"--times must be positive and increasing, got {args.times}")
    rows = sample(args.scenario, args.times)
    print(format_rows(rows))
    if args.json:
        write_text_atomically(
            args.json, json.dumps({"scenario": args.scenario, "rows": rows}, indent=1))
        print(f"numbers: {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
