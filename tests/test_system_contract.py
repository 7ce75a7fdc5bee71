"""Drake's system contract for InHandPoseEstimator: everything that changes lives in the
Context. Two contexts of one estimator, stepped alternately, estimate as two estimators each
stepped alone; a cloned context continues as its original; each context has its own scratch."""

import importlib.resources

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from drake_inhand.logs.open_log import open_log
from drake_inhand.sim.scenario import estimation_setup, load_scenario
from drake_inhand.systems.estimator import InHandPoseEstimator, StepTimer

PERIOD = 0.005
STEPS = 120  # 0.6 s: the grasp closes and several contacts are added


@pytest.fixture(scope="module")
def samples():
    """Two different input streams at the estimator's period, from the shipped power-grasp
    log (its fingers close at its end; the last sample is then held): one from 0.1 s of the
    log, the other from 0.15 s with offset joint angles and stronger torques."""
    path = importlib.resources.files("drake_inhand") / "data" / "power_grasp_sample.npz"
    log = open_log(path)
    every = int(round(PERIOD / (log.t[1] - log.t[0])))
    stamps = PERIOD * np.arange(STEPS)

    def stream(start: float, dq: float | np.ndarray = 0.0, torque_scale: float = 1.0):
        k = np.minimum(every * np.arange(STEPS) + int(round(start / PERIOD)) * every,
                       len(log.t) - 1)
        return stamps, log.q[k] + dq, log.v[k], torque_scale * log.tau[k]

    offset = 0.01 * np.sin(np.arange(log.q.shape[1]))
    return log, stream(0.1), stream(0.15, offset, 1.3)


@pytest.fixture(scope="module")
def setup(samples):
    log = samples[0]
    _, scenario = load_scenario(log.scenario)
    setup = estimation_setup(scenario, RigidTransform(log.X_PO_init))
    setup.estimator.period = PERIOD
    return setup


class Run:
    """One context of an estimator, stepped one sample at a time by its own Simulator."""

    def __init__(self, estimator, context, samples):
        self.estimator, self.context, self.samples = estimator, context, samples
        self.simulator = Simulator(estimator, context)
        self.poses, self.covariances, self.links = [], [], []

    def step(self, k: int) -> None:
        t, q, v, tau = self.samples
        estimator, context = self.estimator, self.context
        estimator.get_q_input_port().FixValue(context, q[k])
        estimator.get_v_input_port().FixValue(context, v[k])
        estimator.get_tau_input_port().FixValue(context, tau[k])
        estimator.get_sample_time_input_port().FixValue(context, [t[k]])
        # The periodic step at k·PERIOD takes sample k; the simulator stops half-way to the next.
        self.simulator.AdvanceTo((k + 0.5) * PERIOD)
        self.poses.append(estimator.get_X_PO_matrix_output_port().Eval(context).copy())
        self.covariances.append(estimator.GetStateCovariance(context))
        self.links.append([c.link for c in estimator.get_contacts_output_port().Eval(context)])

    def assert_same_as(self, other: "Run", first_step: int = 0) -> None:
        """Bit for bit the estimates of ``other`` from its step ``first_step``, where this
        run's records begin."""
        np.testing.assert_array_equal(np.array(self.poses), np.array(other.poses[first_step:]))
        for ours, theirs in zip(self.covariances, other.covariances[first_step:], strict=True):
            np.testing.assert_array_equal(ours, theirs)
        assert self.links == other.links[first_step:]


def alone(setup, samples) -> Run:
    estimator = InHandPoseEstimator(setup)
    run = Run(estimator, estimator.CreateDefaultContext(), samples)
    for k in range(STEPS):
        run.step(k)
    return run


@pytest.fixture(scope="module")
def references(setup, samples):
    _, first, second = samples
    return alone(setup, first), alone(setup, second)


def test_two_contexts_stepped_alternately_estimate_as_two_estimators_alone(
        setup, samples, references):
    _, first, second = samples
    estimator = InHandPoseEstimator(setup)
    a = Run(estimator, estimator.CreateDefaultContext(), first)
    b = Run(estimator, estimator.CreateDefaultContext(), second)
    for k in range(STEPS):
        a.step(k)
        b.step(k)
    alone_a, alone_b = references
    a.assert_same_as(alone_a)
    b.assert_same_as(alone_b)
    # The two streams lead to different estimates and contacts: a shared scratch would show.
    assert len(alone_a.links[-1]) >= 3 and alone_a.links != alone_b.links
    assert np.abs(alone_a.poses[-1] - alone_b.poses[-1]).max() > 1e-4
    assert estimator.filter_state(a.context).contacts_added >= 3


def test_a_cloned_context_continues_as_its_original(setup, samples, references):
    _, first, _ = samples
    estimator = InHandPoseEstimator(setup)
    original = Run(estimator, estimator.CreateDefaultContext(), first)
    half = STEPS // 2
    for k in range(half):
        original.step(k)
    clone = Run(estimator, original.context.Clone(), first)
    assert clone.context.get_time() == original.context.get_time()
    assert estimator.context_filter(clone.context) is not estimator.context_filter(
        original.context)
    for k in range(half, STEPS):
        original.step(k)
        clone.step(k)
    reference = references[0]
    original.assert_same_as(reference)
    clone.assert_same_as(reference, half)


def test_each_context_has_its_own_scratch_over_one_shared_model(setup):
    estimator = InHandPoseEstimator(setup)
    contexts = [estimator.CreateDefaultContext(), estimator.CreateDefaultContext()]
    contexts.append(contexts[0].Clone())
    filters = [estimator.context_filter(context) for context in contexts]
    # The same context keeps its filter; no two contexts share one, nor the system's model.
    assert estimator.context_filter(contexts[0]) is filters[0]
    models = [f.model for f in filters] + [estimator.model]
    assert len({id(model) for model in models}) == 4
    assert len({id(model.plant_context()) for model in models}) == 4
    # Querying one context's model leaves the others' configuration as it was.
    X_PO = RigidTransform([0.01, 0.02, 0.03])
    models[0].set_configuration(np.full(models[0].num_joints, 0.3), X_PO)
    gaps = [model.link_gap_arrays([0])[0][0] for model in models]
    assert gaps[0] != gaps[1] and gaps[1] == gaps[2] == gaps[3]
    # The immutable description is shared, not copied per context.
    assert all(model.link_spheres is estimator.model.link_spheres for model in models)


def test_the_step_timer_is_a_side_channel_outside_the_state(setup, samples):
    _, first, _ = samples
    estimator = InHandPoseEstimator(setup)
    run = Run(estimator, estimator.CreateDefaultContext(), first)
    for k in range(5):
        run.step(k)
    np.testing.assert_array_equal(estimator.step_timer.stamps, first[0][:5])
    assert all(seconds > 0 for seconds in estimator.step_timer.seconds)
    state = estimator.filter_state(run.context)
    assert not any("wall" in name or "seconds" in name for name in vars(state))


def test_the_step_timer_holds_the_last_steps_in_constant_memory():
    timer = StepTimer(capacity=4)
    assert np.isnan(timer.last()) and len(timer.stamps) == 0
    for k in range(10):
        timer.record(0.05 * k, 1e-4 * k)
    assert timer.count == 10 and timer.last() == pytest.approx(9e-4)
    np.testing.assert_allclose(timer.stamps, [0.30, 0.35, 0.40, 0.45])
    np.testing.assert_allclose(timer.seconds, [6e-4, 7e-4, 8e-4, 9e-4])
    held = timer.at(np.array([0.05, 0.40]))
    assert np.isnan(held[0]) and held[1] == pytest.approx(8e-4)
