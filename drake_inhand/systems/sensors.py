"""Joint sensor model: sampling rate, Gaussian noise, bias and quantisation.

The simulated diagram (docs/design.md, 'The simulated diagram') passes the plant's true joint
positions, velocities and torques through a :class:`JointSensorModel` before the estimator
sees them, so that the estimator is tested against measurements that look like a real hand's.

Which torque the sensor reports is the diagram builder's choice; the sensor only labels it
(:attr:`JointSensorConfig.torque_kind`) so that the estimator's torque source knows whether to
convert actuator torque to external torque (docs/design.md, 'Actuator and external torque').

The maths is plain numpy (:func:`corrupt`, :func:`standard_normal_draws`,
:func:`per_joint_vector`); the LeafSystem only unpacks the context and calls it.
"""

import dataclasses as dc
import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from drake_inhand.estimation.estimator_config import TORQUE_KINDS
from drake_inhand.systems.sensor_faults import SensorFaults, apply_faults, fault_draws, is_dropped

STAMP_TOLERANCE = 1e-7
"""A sample stamped t is visible from t − STAMP_TOLERANCE (s) on: event times meant to
coincide (n·50 ms and k·1 ms) differ by round-off, far below any sample spacing."""

MAX_RATE_HZ = 20_000.0
"""Highest joint sensor rate (Hz) a configuration may ask for. The plant's state changes only
at its steps (1–5 ms, sampled output ports), so samples above 1 kHz repeat; 20 kHz is far
above a hand's joint sensors (hundreds of Hz to a few kHz), while each sample is a Python
event to simulate: 1e9 Hz did not finish a simulated second in minutes."""

@dc.dataclass
class JointSensorConfig:
    """Noise, bias, quantisation and rate of the joint sensors (all SI units)."""

    # Sampling rate of all joint channels, in Hz, at most MAX_RATE_HZ. Outputs are held
    # between samples.
    rate_hz: float = 1000.0

    # Standard deviation of the white Gaussian noise on joint positions, in rad.
    sigma_q: float = 0.002

    # Standard deviation of the white Gaussian noise on joint velocities, in rad/s.
    sigma_v: float = 0.02

    # Standard deviation of the white Gaussian noise on joint torques, in N·m.
    sigma_tau: float = 0.02

    # Constant bias added to joint positions, in rad: empty = zero, one value = the same for
    # every joint, else one value per joint (in the plant's joint order).
    bias_q: list[float] = dc.field(default_factory=list)

    # Constant bias added to joint torques, in N·m: empty, one value, or one per joint.
    bias_tau: list[float] = dc.field(default_factory=list)

    # Resolution of the joint position readings (encoder step), in rad; 0 = not quantised.
    quantum_q: float = 0.0

    # Resolution of the joint torque readings, in N·m; 0 = not quantised.
    quantum_tau: float = 0.0

    # What the torque channel reports: "actuator" = the net actuator torque, as a real Allegro
    # reports (commanded torque from motor current); "external" = the joint torque caused by
    # contacts, as a DLR joint torque sensor reports after model compensation.
    torque_kind: str = "actuator"

    # Injected faults (bias, drops, gap, spikes, stuck joint, more noise); none by default.
    faults: SensorFaults = dc.field(default_factory=SensorFaults)

    def validate(self, num_joints, where):
        """Raise ``ValueError`` if the configuration is unusable for ``num_joints`` joints.

        Parameters
        ----------
        num_joints : int
            Number of joints m the sensor measures.
        where : str
            Where the configuration came from (e.g. the scenario file), put at the start of
            every error message.

        Every number must be finite, ``rate_hz`` in (0, :data:`MAX_RATE_HZ`] Hz.
        """
        if not _is_finite_number(self.rate_hz) or not 0 < self.rate_hz <= MAX_RATE_HZ:
            raise ValueError(
                f"{where}: sensor field 'rate_hz' is {self.rate_hz!r}; expected a sampling "
                f"rate > 0 and at most {MAX_RATE_HZ:g} Hz (the plant steps at 1–5 ms: faster "
                "samples repeat, and each is an event to simulate)"
            )
        for name, unit in (
            ("sigma_q", "rad"),
            ("sigma_v", "rad/s"),
            ("sigma_tau", "N·m"),
            ("quantum_q", "rad"),
            ("quantum_tau", "N·m"),
        ):
            value = getattr(self, name)
            if not _is_finite_number(value) or value < 0:
                raise ValueError(
                    f"{where}: sensor field '{name}' is {value!r}; expected a finite value "
                    f">= 0 {unit}"
                )
        for name in ("bias_q", "bias_tau"):
            per_joint_vector(getattr(self, name), num_joints, f"{where}: sensor field '{name}'")
        if self.torque_kind not in TORQUE_KINDS:
            raise ValueError(
                f"{where}: sensor field 'torque_kind' is {self.torque_kind!r}; expected one "
                f"of {', '.join(repr(kind) for kind in TORQUE_KINDS)}"
            )
        self.faults.validate(num_joints, where)

def _is_finite_number(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)

def per_joint_vector(values, num_joints, what="value"):
    """Expand a bias list from a config to one value per joint.

    Parameters
    ----------
    values : list[float]
        Empty (zero for every joint), one value (the same for every joint), or ``num_joints``
        values.
    num_joints : int
        Number of joints m.
    what : str
        Name used in the error message (e.g. ``"scenario.yaml: sensor field 'bias_q'"``).

    Returns
    -------
    vector : numpy.ndarray (m,)
    """
    array = np.asarray(values, dtype=float).reshape(-1)
    if array.size == 0:
        return np.zeros(num_joints)
    if array.size not in (1, num_joints):
        raise ValueError(
            f"{what} has {array.size} values; expected 0 (no bias), 1 (the same for every "
            f"joint) or {num_joints} (one per joint)"
        )
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{what} contains non-finite values {array.tolist()}")
    return np.broadcast_to(array, (num_joints,)).copy()

def sample_index_at(time, rate_hz):
    """Index k of the sample taken at ``time`` (s) by a sensor sampling at ``rate_hz`` (Hz)."""
    return int(round(time * rate_hz))

def standard_normal_draws(seed, sample_index, num_joints):
    """Standard normal draws for one sample, a function of ``(seed, sample_index)`` only.

    The generator is seeded with ``numpy.random.SeedSequence((seed, sample_index))``, so a
    sample's noise does not depend on which samples were drawn before it, nor on how often it
    was evaluated. (A ``Philox`` generator with ``counter=sample_index`` would not do: its
    streams for neighbouring counters overlap, shifted by one block.)

    Parameters
    ----------
    seed : int
        Non-negative seed of the sensor.
    sample_index : int
        Non-negative sample index k.
    num_joints : int
        Number of joints m.

    Returns
    -------
    draws : numpy.ndarray (3, m)
        Rows, drawn in this order: q noise, v noise, tau noise.
    """
    rng = np.random.default_rng(np.random.SeedSequence((seed, sample_index)))
    return rng.standard_normal((3, num_joints))

def corrupt(truth, bias, sigma, quantum, normal_draws):
    """Measurement of ``truth``: add bias and scaled noise, then quantise.

    ``measured = truth + bias + sigma * normal_draws``, then, if ``quantum > 0``, rounded to
    the nearest multiple of ``quantum`` (ties to even).

    Parameters
    ----------
    truth : numpy.ndarray (m,)
        True values.
    bias : numpy.ndarray (m,) or float
        Constant bias, same units as ``truth``.
    sigma : float
        Noise standard deviation, same units as ``truth``.
    quantum : float
        Resolution, same units as ``truth``; 0 means no quantisation.
    normal_draws : numpy.ndarray (m,)
        Standard normal draws.

    Returns
    -------
    measured : numpy.ndarray (m,)
    """
    measured = np.asarray(truth, dtype=float) + bias + sigma * np.asarray(normal_draws)
    if quantum > 0:
        measured = quantum * np.round(measured / quantum)
    return measured

class JointSensorModel(LeafSystem):
    """Samples true joint positions, velocities and torques and corrupts them.

    .. pydrake_system::
        name: JointSensorModel
        input_ports:
        - q_true
        - v_true
        - tau_true
        output_ports:
        - q
        - v
        - tau
        - sample_time

    All ports are vectors of size m = ``num_joints`` except ``sample_time`` (size 1), the time
    in seconds of the sample the other outputs hold. The outputs are causal: at time t they
    hold the newest sample stamped at or before t (within ``STAMP_TOLERANCE``), whichever
    order Drake runs events meant to be simultaneous in.

    A periodic discrete update at ``config.rate_hz`` (offset 0) at ``t_(k-1)`` takes sample k,
    stamped ``t_k = k / rate_hz`` (the plant's sampled output there is already x_k), and stores
    ``q = q_true + bias_q + sigma_q·n``, ``v = v_true + sigma_v·n``,
    ``tau = tau_true + bias_tau + sigma_tau·n`` (then quantised, see :func:`corrupt`, and with
    any :class:`SensorFaults`) in the discrete state; the outputs read only that state and the
    time, so they are piecewise constant and have no direct feedthrough from the inputs. An
    initialization event takes the sample at the initial time as well, so the outputs hold a
    measurement (not the default state) from the first step on.

    The noise ``n`` of sample k depends only on ``(seed, k)`` (:func:`standard_normal_draws`):
    a new Simulator with the same seed reproduces bit-identical measurements.

    The torque channel passes on whatever torque is connected to ``tau_true``;
    :attr:`torque_kind` says which kind that is.
    """

    def __init__(self, config, num_joints, seed):
        """
        Parameters
        ----------
        config : JointSensorConfig
            Noise, bias, quantisation and rate; validated here.
        num_joints : int
            Number of joints m (size of every port except ``sample_time``).
        seed : int
            Non-negative seed of the noise.
        """
        super().__init__()
        if isinstance(num_joints, bool) or not isinstance(num_joints, (int, np.integer)):
            raise ValueError(f"JointSensorModel: num_joints is {num_joints!r}; expected an int")
        if num_joints < 1:
            raise ValueError(f"JointSensorModel: num_joints is {num_joints}; expected >= 1")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"JointSensorModel: seed is {seed!r}; expected an int >= 0")
        config.validate(num_joints, "JointSensorModel")
        self._config = dc.replace(config)
        self._num_joints = int(num_joints)
        self._seed = int(seed)
        self._bias_q = per_joint_vector(config.bias_q, self._num_joints)
        self._bias_tau = per_joint_vector(config.bias_tau, self._num_joints)

        # Input ports.
        self._q_true_port = self.DeclareVectorInputPort("q_true", self._num_joints)
        self._v_true_port = self.DeclareVectorInputPort("v_true", self._num_joints)
        self._tau_true_port = self.DeclareVectorInputPort("tau_true", self._num_joints)

        # State: the held sample, one group per output. The time starts as NaN so that a
        # context that never took a sample says so.
        nan_vector = np.full(self._num_joints, np.nan)
        self._q_state = self.DeclareDiscreteState(BasicVector(nan_vector))
        self._v_state = self.DeclareDiscreteState(BasicVector(nan_vector))
        self._tau_state = self.DeclareDiscreteState(BasicVector(nan_vector))
        self._sample_time_state = self.DeclareDiscreteState(BasicVector([np.nan]))
        # The sample before the newest, in the same layout: the newest one is stamped a
        # period ahead of the update that took it (see the events below).
        self._previous_states = [self.DeclareDiscreteState(BasicVector(nan_vector))
                                 for _ in range(3)] + [
                                     self.DeclareDiscreteState(BasicVector([np.nan]))]
        self._newest_states = [self._q_state, self._v_state, self._tau_state,
                               self._sample_time_state]

        # Events.
        # With Drake's sampled output ports the plant's step to x_k is applied before the
        # discrete update at t_(k-1), so the update at t_(k-1) reads x_k: it takes sample k
        # (noise draw k, stamped k/rate), shown from t_k on.
        self.DeclareInitializationDiscreteUpdateEvent(self._take_first_sample)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=1.0 / config.rate_hz, offset_sec=0.0, update=self._take_next_sample
        )

        # Output ports: of the two held samples, the newest one whose stamp has come.
        ports = []
        for name, group, size in (("q", 0, self._num_joints), ("v", 1, self._num_joints),
                                  ("tau", 2, self._num_joints), ("sample_time", 3, 1)):
            ports.append(self.DeclareVectorOutputPort(
                name, size, lambda context, output, group=group: output.SetFromVector(
                    self._visible(context, group)),
                prerequisites_of_calc={self.time_ticket(), self.xd_ticket()}))
        self._q_port, self._v_port, self._tau_port, self._sample_time_port = ports

    @property
    def torque_kind(self):
        """``"actuator"`` or ``"external"``: what the ``tau`` output reports."""
        return self._config.torque_kind

    @property
    def num_joints(self):
        """Number of joints m."""
        return self._num_joints

    @property
    def period(self):
        """Sampling period in seconds."""
        return 1.0 / self._config.rate_hz

    def get_q_true_input_port(self):
        return self._q_true_port

    def get_v_true_input_port(self):
        return self._v_true_port

    def get_tau_true_input_port(self):
        return self._tau_true_port

    def get_q_output_port(self):
        return self._q_port

    def get_v_output_port(self):
        return self._v_port

    def get_tau_output_port(self):
        return self._tau_port

    def get_sample_time_output_port(self):
        return self._sample_time_port

    def _visible(self, context, group: int) -> np.ndarray:
        newest_time = context.get_discrete_state(self._sample_time_state).GetAtIndex(0)
        use_newest = not newest_time > context.get_time() + STAMP_TOLERANCE
        states = self._newest_states if use_newest else self._previous_states
        return context.get_discrete_state(states[group]).value()

    def _take_first_sample(self, context, discrete_state):
        self._take_sample(context, discrete_state, 0)
        for newest, previous in zip(self._newest_states, self._previous_states, strict=True):
            discrete_state.get_mutable_vector(previous).SetFromVector(
                discrete_state.get_vector(newest).value())

    def _take_next_sample(self, context, discrete_state):
        # The update at t_j takes sample j + 1 (see the events above); from the tick, not
        # from the held sample, which a dropped sample leaves behind.
        index = sample_index_at(context.get_time(), self._config.rate_hz) + 1
        faults = self._config.faults
        if is_dropped(faults, fault_draws(faults, self._seed, index, self._num_joints),
                      index / self._config.rate_hz):
            return  # never delivered: the last sample stays on show
        for newest, previous in zip(self._newest_states, self._previous_states, strict=True):
            discrete_state.get_mutable_vector(previous).SetFromVector(
                context.get_discrete_state(newest).value())
        self._take_sample(context, discrete_state, index)

    def _take_sample(self, context, discrete_state, index: int):
        config = self._config
        time = index / config.rate_hz
        draws = standard_normal_draws(self._seed, index, self._num_joints)
        scale = config.faults.noise_scale
        q = corrupt(
            self._q_true_port.Eval(context),
            self._bias_q,
            scale * config.sigma_q,
            config.quantum_q,
            draws[0],
        )
        v = corrupt(self._v_true_port.Eval(context), 0.0, scale * config.sigma_v, 0.0, draws[1])
        tau = corrupt(
            self._tau_true_port.Eval(context),
            self._bias_tau,
            scale * config.sigma_tau,
            config.quantum_tau,
            draws[2],
        )
        q, tau = apply_faults(config.faults,
                              fault_draws(config.faults, self._seed, index, self._num_joints),
                              time, q, tau, context.get_discrete_state(self._q_state).value())
        discrete_state.get_mutable_vector(self._q_state).SetFromVector(q)
        discrete_state.get_mutable_vector(self._v_state).SetFromVector(v)
        discrete_state.get_mutable_vector(self._tau_state).SetFromVector(tau)
        discrete_state.get_mutable_vector(self._sample_time_state).SetFromVector([time])
