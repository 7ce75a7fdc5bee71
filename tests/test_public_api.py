"""The public API: what ``import drake_inhand`` offers, and the estimator's ports as its
docstring documents them (names, sizes, layouts), so that the documentation cannot drift."""

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, PortDataType

import drake_inhand as di
from drake_inhand.model import resources

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def estimator():
    setup = di.load_setup(resources.DIAGRAMS_DIR / "setups" / "power_grasp.yaml")
    return di.InHandPoseEstimator(setup)


def test_the_package_exports_its_public_names():
    assert di.__all__ and len(set(di.__all__)) == len(di.__all__)
    for name in di.__all__:
        assert getattr(di, name) is not None, name
    with open(ROOT / "pyproject.toml", "rb") as file:
        assert di.__version__ == tomllib.load(file)["project"]["version"]
    assert issubclass(di.SetupError, ValueError)


def _port_table(doc: str) -> dict[str, str]:
    """Port name -> size column of the table in the estimator's docstring."""
    table = doc.split("=====")[1:]  # from the table's first border on
    rows = {}
    for line in "=====".join(table).splitlines():
        match = re.match(r"^\s{4}([A-Za-z_]+)\s{2,}(\S+)\s{2,}", line)
        if match and match.group(1) != "port":
            rows[match.group(1)] = match.group(2)
    return rows


def test_every_port_is_documented_with_its_size(estimator):
    table = _port_table(di.InHandPoseEstimator.__doc__)
    ports = {estimator.get_input_port(i) for i in range(estimator.num_input_ports())}
    ports |= {estimator.get_output_port(i) for i in range(estimator.num_output_ports())}
    assert sorted(table) == sorted(port.get_name() for port in ports)
    block = di.InHandPoseEstimator.__doc__.split(".. pydrake_system::")[1].split("Ports")[0]
    sizes = {"m": len(estimator.joint_names), "L": len(estimator.link_names)}
    for port in ports:
        name, size = port.get_name(), table[port.get_name()]
        assert re.search(rf"- {name}\b", block), name
        if size == "abstract":
            assert port.get_data_type() == PortDataType.kAbstractValued, name
        else:
            assert port.get_data_type() == PortDataType.kVectorValued, name
            assert port.size() == (sizes[size] if size in sizes else int(size)), name
    assert table["diagnostics_vector"] == str(len(di.DIAGNOSTICS))


def test_each_port_has_its_accessor(estimator):
    accessors = [name for name in dir(estimator) if re.fullmatch(r"get_\w+_(input|output)_port",
                                                                 name)]
    names = {getattr(estimator, accessor)().get_name() for accessor in accessors}
    assert len(accessors) == estimator.num_input_ports() + estimator.num_output_ports()
    assert len(names) == len(accessors)
    assert estimator.get_estimated_pose_output_port().get_name() == "X_PO"
    assert estimator.get_X_PO_init_input_port().get_name() == "X_PO_init"
    assert estimator.get_contact_force_sigmas_output_port().get_name() == "contact_force_sigmas"


def test_the_vector_outputs_have_the_documented_layouts(estimator):
    context = estimator.CreateDefaultContext()
    X_PO = RigidTransform(RotationMatrix.MakeXRotation(0.4) @ RotationMatrix.MakeZRotation(0.2),
                          [0.01, -0.02, 0.03])
    P = np.arange(36.0).reshape(6, 6)
    P = P @ P.T + np.eye(6)
    estimator.SetStateEstimateAndCovariance(context, X_PO, P)
    matrix = estimator.get_X_PO_matrix_output_port().Eval(context)
    # Row-major 4x4: the translation is the last column's first three entries.
    np.testing.assert_array_equal(matrix[[3, 7, 11]], X_PO.translation())
    np.testing.assert_array_equal(matrix.reshape(4, 4), X_PO.GetAsMatrix4())
    covariance = estimator.get_pose_covariance_output_port().Eval(context)
    np.testing.assert_array_equal(covariance.reshape(6, 6), P)
    assert covariance[1] == P[0, 1] and covariance[6] == P[1, 0]
    diagnostics = estimator.get_diagnostics_vector_output_port().Eval(context)
    assert len(diagnostics) == len(di.DIAGNOSTICS) and np.isnan(diagnostics[0])
    assert di.DIAGNOSTICS[:4] == ("time", "nis", "nis_dof", "num_contacts")
    for port in (estimator.get_in_contact_output_port(),
                 estimator.get_contact_forces_output_port()):
        np.testing.assert_array_equal(port.Eval(context), np.zeros(len(estimator.link_names)))


def test_a_users_diagram_adds_the_estimator_in_a_few_lines(estimator):
    """Sample time optional: with q, v and tau exported and nothing on sample_time, the
    estimator steps on the context's clock."""
    builder = DiagramBuilder()
    added = di.add_inhand_pose_estimator(builder, estimator.setup)
    for name in ("q", "v", "tau"):
        builder.ExportInput(added.GetInputPort(name), name)
    builder.ExportOutput(added.get_X_PO_matrix_output_port(), "X_PO")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    m = len(added.joint_names)
    for name in ("q", "v", "tau"):
        diagram.GetInputPort(name).FixValue(context, np.zeros(m))
    simulator = Simulator(diagram, context)
    simulator.AdvanceTo(2.5 * added.setup.estimator.period)
    state = added.filter_state(added.GetMyContextFromRoot(context))
    assert state.steps == 3 and state.time == pytest.approx(2 * added.setup.estimator.period)
    X_PO = diagram.GetOutputPort("X_PO").Eval(context).reshape(4, 4)
    np.testing.assert_allclose(X_PO, estimator.setup.X_PO_init.GetAsMatrix4(), atol=1e-12)


def test_every_public_name_resolves_and_the_maths_loads_without_drake_systems():
    import subprocess
    import sys

    import drake_inhand as di

    for name in di.__all__:
        assert getattr(di, name) is not None, name
    assert sorted(dir(di)) == sorted(di.__all__)
    probe = ("import sys, drake_inhand.estimation.filter_step; "
             "print('pydrake.systems.framework' in sys.modules)")
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                            check=True, timeout=120)
    assert result.stdout.strip() == "False"


def test_a_shipped_setup_that_does_not_exist_lists_the_shipped_ones():
    import drake_inhand as di

    with pytest.raises(FileNotFoundError, match="power_grasp"):
        di.shipped_setup("no_such_scenario")
