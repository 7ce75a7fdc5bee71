"""Screening of joint position readings against the joint velocities: a stuck encoder;
the joints' motion over a step from both.

A position reading that stops while its joint's velocity says it moves is a stuck sensor
(or a broken cable), not a still finger. Each joint keeps a dead-reckoned position: the
integral of its velocity, pulled towards the reading with time constant τ,

    q_dr ← q_dr + ½ (v + v_prev) Δt + (Δt / τ) (q − q_dr).

A healthy reading stays within a few σ_q of it; one stuck while the joint turns at ω falls
behind by ~ω τ. A joint whose reading is further than ``threshold`` from q_dr is suspect: its
reading is replaced by q_dr (which then follows the velocity alone) until the two agree to
half the threshold again. Over a step longer than ``max_dt`` (dropped samples, a gap) the
trapezoid of two velocities says little about the motion in between: trusted joints then
take their readings as they are and restart the dead reckoning from them.

``fused_joint_displacement`` is the prediction's joint motion over a step: the readings'
difference and the velocities' trapezoid (the paper's ``q̇ Δt``), weighted by their noise.
Plain numpy.
"""

from __future__ import annotations

import numpy as np


def screen_readings(q: np.ndarray, v: np.ndarray, v_prev: np.ndarray, dt: float,
                    q_dr: np.ndarray, suspect: np.ndarray, threshold: float,
                    time_constant: float, max_dt: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step of the screen; returns (q to use, new q_dr, new suspect flags).

    Parameters
    ----------
    q, v, v_prev : (m,) this sample's reading and velocity, and the last step's velocity.
    dt : time since the last step (s).
    q_dr, suspect : (m,) the screen's state after the last step.
    threshold : rad; time_constant : τ (s); max_dt : the longest step judged (s).
    """
    predicted = q_dr + 0.5 * (v + v_prev) * dt
    if dt > max_dt:
        q_dr = np.where(suspect, predicted, q)
        return q_dr.copy(), q_dr, suspect
    gain = min(dt / time_constant, 1.0)
    gap = np.abs(q - predicted)
    suspect = np.where(suspect, gap > 0.5 * threshold, gap > threshold)
    # A trusted joint pulls its dead reckoning towards the reading; a suspect one does not.
    q_dr = np.where(suspect, predicted, predicted + gain * (q - predicted))
    return np.where(suspect, q_dr, q), q_dr, suspect


def fused_joint_displacement(q_a, q_b, v_a, v_b, dt: float, sigma_q: float,
                             sigma_v: float) -> np.ndarray:
    """The joints' motion from sample a to sample b, dt (s) apart: Δq and the trapezoid of v,
    weighted by their noise (σ_q rad, σ_v rad/s; zero: that signal is exact).

    Δq carries 2σ_q² of noise whatever the step, ∫v dt only (σ_v Δt)²: at 1 kHz Δq alone
    would make the unobservable directions of the pose a random walk.
    """
    weight_q = 1.0 / (2.0 * sigma_q**2) if sigma_q > 0 else np.inf
    weight_v = 1.0 / (sigma_v * dt) ** 2 if sigma_v * dt > 0 else np.inf
    dq = q_b - q_a
    dq_v = 0.5 * (v_a + v_b) * dt
    if np.isinf(weight_q):
        return dq
    if np.isinf(weight_v):
        return dq_v
    return (weight_q * dq + weight_v * dq_v) / (weight_q + weight_v)
