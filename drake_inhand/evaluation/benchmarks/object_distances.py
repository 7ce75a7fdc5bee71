"""The estimator model's distance queries on the bottle and on a cylinder of its size, compiled
and through SceneGraph: what an object of primitive shapes costs a step.

    python -m drake_inhand.evaluation.benchmarks.object_distances --json out/object_distances.json

The power grasp's setup, its object once the bottle (its hull) and once the cylinder about
z_O that the hull spans (its radius, length and centre); the same configurations for each: the hand
between the grasp script's first and last targets, with noise, the object at the scenario's
pose. Per model, µs a call of ``link_object_distances`` (detection's query) and of
``link_gap_arrays`` (the flat links' gaps, for the links near the object), each including
``set_configuration``; the least of ``--passes`` passes.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from drake_inhand.evaluation.benchmarks import command_parser
from drake_inhand.logs.atomic_files import write_text_atomically
from drake_inhand.model.estimator_model import EstimatorModel
from drake_inhand.sim.scenario import estimation_setup, load_scenario

# How near (m) a link must be to the object for its gap to be asked.
NEAR = 0.01

_SDF = """<?xml version="1.0"?>
<sdf version="1.9"><model name="can"><link name="can">
  <inertial><mass>0.2</mass><inertia><ixx>1e-4</ixx><iyy>1e-4</iyy><izz>1e-4</izz>
  <ixy>0</ixy><ixz>0</ixz><iyz>0</iyz></inertia></inertial>
  <collision name="collision"><pose>{centre}</pose><geometry><cylinder>
    <radius>{radius}</radius><length>{length}</length></cylinder></geometry></collision>
</link></model></sdf>
"""


def hull_cylinder(model: EstimatorModel) -> dict:
    """The cylinder about z_O that the object's hull spans: radius, length and centre (m)."""
    shape, X_OG = model.object_shapes()[0]
    hull = shape.GetConvexHull()
    points = np.array([X_OG @ hull.vertex(i) for i in range(hull.num_vertices())])
    low, high = points[:, 2].min(), points[:, 2].max()
    return {"radius": float(np.hypot(points[:, 0], points[:, 1]).max()),
            "length": float(high - low), "centre": f"0 0 {(low + high) / 2} 0 0 0"}


def configurations(scenario, count: int, seed: int = 0) -> np.ndarray:
    """(count, m) joint angles between the grasp script's first and last targets, with
    0.05 rad of noise, in the script's joint order."""
    rng = np.random.default_rng(seed)
    first = np.asarray(scenario.grasp.waypoints[0].q)
    last = np.asarray(scenario.grasp.waypoints[-1].q)
    shares = np.linspace(0.0, 1.0, count)[:, None]
    return first + shares * (last - first) + rng.normal(0.0, 0.05, (count, len(first)))


def time_calls(model: EstimatorModel, qs: np.ndarray, X_PO, passes: int) -> dict:
    """µs a call of the two queries over ``qs``, the least of ``passes`` passes."""
    near = sorted({d.link for q in qs for d in
                   (model.set_configuration(q, X_PO), model.link_object_distances(NEAR))[1]})
    timings = {"link_object_distances": np.inf, "link_gap_arrays": np.inf}
    for _ in range(passes):
        start = time.perf_counter()
        for q in qs:
            model.set_configuration(q, X_PO)
            model.link_object_distances(NEAR)
        timings["link_object_distances"] = min(timings["link_object_distances"],
                                               time.perf_counter() - start)
        start = time.perf_counter()
        for q in qs:
            model.set_configuration(q, X_PO)
            model.link_gap_arrays(near)
        timings["link_gap_arrays"] = min(timings["link_gap_arrays"], time.perf_counter() - start)
    return {key: 1e6 * value / len(qs) for key, value in timings.items()} | {
        "links_near": len(near), "fallbacks": model.distance_fallbacks}


def main(argv=None) -> int:
    parser = command_parser("drake_inhand.evaluation.benchmarks.object_distances", __doc__)
    parser.add_argument("--configurations", type=int, default=50)
    parser.add_argument("--passes", type=int, default=5)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    if args.configurations < 1 or args.passes < 1:
        parser.error("--configurations and --passes must be at least 1")
    _, scenario = load_scenario("power_grasp")
    qs = configurations(scenario, args.configurations)
    X_PO = scenario.object.X_PO.GetDeterministicValue()
    bottle = EstimatorModel(estimation_setup(scenario))
    size = hull_cylinder(bottle)
    with tempfile.TemporaryDirectory() as folder:
        sdf = Path(folder) / "can.sdf"
        sdf.write_text(_SDF.format(**size))
        cylinder = estimation_setup(scenario)
        cylinder.object_model, cylinder.object_body = sdf.as_uri(), "can"
        rows = {
            "bottle": time_calls(bottle, qs, X_PO, args.passes),
            "cylinder": time_calls(EstimatorModel(cylinder), qs, X_PO, args.passes),
            "cylinder through SceneGraph": time_calls(EstimatorModel(cylinder, False), qs,
                                                      X_PO, args.passes),
        }
    print("| object | links within 1 cm | link_object_distances (µs) | link_gap_arrays (µs) |")
    print("|---|---|---|---|")
    for name, row in rows.items():
        print(f"| {name} | {row['links_near']} | {row['link_object_distances']:.0f} | "
              f"{row['link_gap_arrays']:.0f} |")
    if args.json:
        write_text_atomically(args.json, json.dumps(
            {"configurations": args.configurations, "passes": args.passes, "cylinder": size,
             "rows": rows}, indent=2) + "\n")
        print(f"numbers: {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
