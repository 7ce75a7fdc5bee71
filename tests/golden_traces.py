"""Golden traces of the estimator: seed 0 of each shipped scenario, both filter backends.

Recorded once, before the package was reorganised, and held bit for bit since: a change that
only moves code must not move a single estimate. ``record`` runs the simulation with the
estimator in the loop (the default backend) and then feeds the logged samples, at the loop
estimator's stamps, to a fresh filter of each backend, keeping per step the pose, the diagonal
of the covariance, the contacts' links, anchors and forces, and the NIS.

    python tests/golden_traces.py   # rewrites tests/golden/*.npz (only on purpose)
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from drake_inhand.sim.scenario import estimation_setup

GOLDEN_DIR = Path(__file__).resolve().parent / "golden"
SCENARIOS = ("fingertip_grasp", "inhand_rotation", "power_grasp")
BACKENDS = ("compiled", "numpy")
# Contacts are padded to this many per step (the Allegro has 16 links that can touch).
MAX_CONTACTS = 24


def record(name: str) -> dict[str, np.ndarray]:
    """The trace of scenario ``name`` at seed 0, as flat arrays keyed by quantity."""
    from pydrake.math import RigidTransform

    from drake_inhand.estimation.filter_state import initial_state
    from drake_inhand.estimation.filter_step import InHandFilter
    from drake_inhand.model.estimator_model import EstimatorModel
    from drake_inhand.sim.scenario import load_scenario
    from drake_inhand.sim.simulate import run_simulation
    from drake_inhand.sim.simulation import initial_pose_covariance

    _, scenario = load_scenario(name)
    result = run_simulation(name, scenario, seed=0, progress=False)
    log, estimate = result.log, result.estimate
    trace = {
        "loop_t": estimate.t, "loop_X_PO": estimate.X_PO, "loop_P_pose": estimate.P_pose,
        "loop_in_contact": estimate.in_contact, "loop_forces": estimate.forces,
        "loop_force_sigmas": estimate.force_sigmas, "loop_nis": estimate.diagnostics["nis"],
    }
    # The simulator's samples the filter steps on (the log at the estimator's stamps).
    used = np.searchsorted(log.t, estimate.t)
    trace |= {"log_q": log.q[used], "log_v": log.v[used], "log_tau": log.tau[used],
              "log_X_PO_true": log.X_PO_true[used]}
    for backend in BACKENDS:
        config = copy.deepcopy(scenario.estimator)
        config.compiled_update = backend == "compiled"
        model = EstimatorModel(estimation_setup(scenario))
        columns = [log.joint_names.index(n) for n in model.joint_names]
        filter_ = InHandFilter(model, config, scenario.sensor.sigma_q, scenario.sensor.sigma_v,
                               scenario.sensor.sigma_tau, log.torque_kind)
        state = initial_state(RigidTransform(log.X_PO_init), initial_pose_covariance(scenario),
                              config)
        steps = len(estimate.t)
        X_PO = np.zeros((steps, 4, 4))
        diag_P = np.full((steps, 6 + 5 * MAX_CONTACTS), np.nan)
        links = np.full((steps, MAX_CONTACTS), -1, dtype=np.int64)
        anchors = np.full((steps, MAX_CONTACTS, 3), np.nan)
        forces = np.full((steps, MAX_CONTACTS, 3), np.nan)
        nis = np.zeros(steps)
        for s, t in enumerate(estimate.t):
            k = int(np.searchsorted(log.t, t))
            filter_.step(state, log.t[k], log.q[k, columns], log.v[k, columns],
                         log.tau[k, columns])
            X_PO[s] = state.X_PO.GetAsMatrix4()
            diagonal = np.diag(state.P)
            diag_P[s, :len(diagonal)] = diagonal
            for i, contact in enumerate(state.contacts):
                links[s, i] = contact.link
                anchors[s, i] = contact.p_OCo
                forces[s, i] = [contact.force, *contact.friction]
            nis[s] = state.nis
        trace |= {f"{backend}_X_PO": X_PO, f"{backend}_diag_P": diag_P,
                  f"{backend}_links": links, f"{backend}_anchors": anchors,
                  f"{backend}_forces": forces, f"{backend}_nis": nis}
    return trace


def golden_path(name: str) -> Path:
    return GOLDEN_DIR / f"{name}_seed0.npz"


if __name__ == "__main__":
    GOLDEN_DIR.mkdir(exist_ok=True)
    for scenario_name in SCENARIOS:
        np.savez_compressed(golden_path(scenario_name), **record(scenario_name))
        print(golden_path(scenario_name))
