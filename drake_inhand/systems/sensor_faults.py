"""Sensor faults the simulated joint sensor can inject: what real hands do to an estimator.

A torque bias on one joint, dropped samples (at random, and a gap), outlier spikes, a stuck
position reading, and more noise. Each fault's randomness is a function of
``(seed, sample index)`` only (``fault_draws``), like the noise: the same seed gives the same
faults. The maths is plain numpy; ``JointSensorModel`` applies it.
"""

import dataclasses as dc

import numpy as np


@dc.dataclass
class SensorFaults:
    """All off by default. Times in s, angles in rad, torques in N·m; joints by index in the
    plant's joint order."""

    # A constant torque bias on one joint: its index (-1: none) and the bias.
    torque_bias_joint: int = -1
    torque_bias: float = 0.0
    # Probability that a sample is dropped (never delivered; the last one stays on show).
    drop_probability: float = 0.0
    # A gap: every sample stamped in [gap_start, gap_start + gap_duration) is dropped.
    gap_start: float = 0.0
    gap_duration: float = 0.0
    # Probability that a sample carries a spike on one random joint: ±spike_q on its position
    # and ±spike_tau on its torque.
    spike_probability: float = 0.0
    spike_q: float = 0.0
    spike_tau: float = 0.0
    # From stuck_time on, the position reading of joint stuck_joint (-1: none) stays put.
    stuck_joint: int = -1
    stuck_time: float = 0.0
    # Multiplies the noise of every channel (sigma_q, sigma_v, sigma_tau).
    noise_scale: float = 1.0

    def validate(self, num_joints: int, where: str) -> None:
        def fail(field, value, expected):
            raise ValueError(f"{where}: sensor field 'faults.{field}' is {value!r}; expected "
                             f"{expected}")
        for field in ("torque_bias_joint", "stuck_joint"):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, int) or \
                    not -1 <= value < num_joints:
                fail(field, value, f"a joint index 0..{num_joints - 1}, or -1 for none")
        for field in ("drop_probability", "spike_probability"):
            value = getattr(self, field)
            if not np.isfinite(value) or not 0.0 <= value <= 1.0:
                fail(field, value, "a probability in [0, 1]")
        for field in ("gap_duration", "spike_q", "spike_tau", "noise_scale"):
            value = getattr(self, field)
            if not np.isfinite(value) or value < 0:
                fail(field, value, "a finite value >= 0")
        for field in ("torque_bias", "gap_start", "stuck_time"):
            value = getattr(self, field)
            if not np.isfinite(value):
                fail(field, value, "a finite value")


@dc.dataclass(frozen=True)
class FaultDraws:
    """The random part of one sample's faults."""

    drop: float  # uniform [0, 1)
    spike: float  # uniform [0, 1)
    spike_joint: int
    spike_sign: float  # ±1


NO_DRAWS = FaultDraws(drop=1.0, spike=1.0, spike_joint=0, spike_sign=1.0)


def fault_draws(faults: SensorFaults, seed: int, sample_index: int, num_joints: int
                ) -> FaultDraws:
    """Draws for sample ``sample_index``, independent of the noise draws (another stream);
    none, without building a generator for the sample, when no fault is random."""
    if faults.drop_probability == 0.0 and faults.spike_probability == 0.0:
        return NO_DRAWS
    rng = np.random.default_rng(np.random.SeedSequence((seed, sample_index, 1)))
    drop, spike = rng.random(2)
    return FaultDraws(float(drop), float(spike), int(rng.integers(num_joints)),
                      float(rng.choice([-1.0, 1.0])))


def is_dropped(faults: SensorFaults, draws: FaultDraws, time: float) -> bool:
    """Whether the sample stamped ``time`` (s) is never delivered."""
    in_gap = faults.gap_start <= time < faults.gap_start + faults.gap_duration
    return bool(in_gap or draws.drop < faults.drop_probability)


def apply_faults(faults: SensorFaults, draws: FaultDraws, time: float, q: np.ndarray,
                 tau: np.ndarray, q_held: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The measured q and tau of the sample stamped ``time`` with its faults; ``q_held`` is
    the position reading on show before it (what a stuck joint keeps reporting)."""
    q, tau = np.array(q, dtype=float), np.array(tau, dtype=float)
    if faults.torque_bias_joint >= 0:
        tau[faults.torque_bias_joint] += faults.torque_bias
    if draws.spike < faults.spike_probability:
        q[draws.spike_joint] += draws.spike_sign * faults.spike_q
        tau[draws.spike_joint] += draws.spike_sign * faults.spike_tau
    stuck = faults.stuck_joint
    if stuck >= 0 and time > faults.stuck_time and np.isfinite(q_held[stuck]):
        q[stuck] = q_held[stuck]
    return q, tau
