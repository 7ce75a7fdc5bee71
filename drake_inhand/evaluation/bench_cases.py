"""What the bench runs: the sensor fault cases, the fields its calibration scales, and the
default size. Data only; ``bench.py`` runs it.

Joint indices are in the Allegro model's order (0–3 index finger: abduction, proximal, medial,
distal), which every scenario's grasp uses.
"""

from drake_inhand.estimation.estimator_config import CALIBRATED_K

# Case name -> (what it does, the SensorFaults fields it sets).
FAULT_CASES = {
    "clean": ("the scenario's own sensor", {}),
    "noise_x5": ("5x the noise on q, v and tau", {"noise_scale": 5.0}),
    "torque_bias": ("+0.1 N·m bias on the index medial joint",
                    {"torque_bias_joint": 2, "torque_bias": 0.1}),
    "drop_10pct": ("10 % of the samples dropped at random", {"drop_probability": 0.1}),
    "gap_200ms": ("no samples for 200 ms from 0.6 s, while the contacts form",
                  {"gap_start": 0.6, "gap_duration": 0.2}),
    "spikes": ("5 % of the samples: ±0.1 rad and ±1 N·m on one joint",
               {"spike_probability": 0.05, "spike_q": 0.1, "spike_tau": 1.0}),
    "stuck_joint": ("the index proximal joint's reading stuck from 1.2 s",
                    {"stuck_joint": 1, "stuck_time": 1.2}),
}

# The calibration sets every model error σ (R) to k times its first estimate and every
# process noise density (Q, a variance rate) to k² times: one knob for how much the models
# are trusted. The defaults are the first estimates times CALIBRATED_K.
CALIBRATED_SIGMAS = ("sigma_q_model", "sigma_tau_model", "sigma_contact_position",
                     "sigma_flat_contact_normal", "sigma_edge_alignment")
CALIBRATED_DENSITIES = ("q_translation", "q_rotation", "q_contact_position", "q_force")


def calibration_scales(k: float) -> dict:
    """EstimatorConfig field -> factor on its default for the calibration's knob k."""
    if not 0 < k < float("inf"):
        raise ValueError(f"the calibration's knob k must be positive and finite, got {k:g}")
    factor = k / CALIBRATED_K
    return {field: factor for field in CALIBRATED_SIGMAS} | {
        field: factor * factor for field in CALIBRATED_DENSITIES}


# Default size: reported accuracy over CLEAN_SEEDS, each fault over FAULT_SEEDS, speed at
# these periods (s) over SPEED_SEEDS. Calibration uses other seeds (CALIBRATION_SEEDS).
CLEAN_SEEDS = "0-29"
FAULT_SEEDS = "0-9"
SPEED_PERIODS = (0.05, 0.001)
SPEED_SEEDS = "0"
CALIBRATION_SEEDS = "100-149"
CALIBRATION_KS = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0)

# The share of steps at which the truth must lie inside the 3σ bands.
COVERAGE_TARGET = 0.97
