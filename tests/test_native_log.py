"""Tests of drake_inhand.logs.native: round trip and every way a file can be bad."""

import dataclasses as dc

import numpy as np
import pytest

from drake_inhand.logs.native import (
    FORMAT_NAME,
    FORMAT_VERSION,
    NativeLog,
    load_native_log,
    save_native_log,
)

NUM_SAMPLES = 50
JOINT_NAMES = [f"joint_{i}" for i in range(16)]
LINK_NAMES = ["link_3", "link_7", "link_11", "link_15"]


def random_rotations(rng, count):
    """(count, 3, 3) rotation matrices from QR factorisations of Gaussian matrices."""
    Q, R = np.linalg.qr(rng.normal(size=(count, 3, 3)))
    Q = Q * np.sign(np.diagonal(R, axis1=1, axis2=2))[:, np.newaxis, :]
    Q[np.linalg.det(Q) < 0, :, 0] *= -1.0
    return Q


def make_log(with_truth=True):
    rng = np.random.default_rng(0)
    t = 0.001 * np.arange(NUM_SAMPLES) + 0.5
    X_PO_true = None
    X_PO_init = None
    in_contact = None
    link_names = []
    if with_truth:
        X_PO_true = np.tile(np.eye(4), (NUM_SAMPLES, 1, 1))
        X_PO_true[:, :3, :3] = random_rotations(rng, NUM_SAMPLES)
        X_PO_true[:, :3, 3] = rng.normal(0.0, 0.05, (NUM_SAMPLES, 3))
        X_PO_init = X_PO_true[0].copy()
        X_PO_init[:3, 3] += [0.01, -0.02, 0.005]
        in_contact = rng.random((NUM_SAMPLES, len(LINK_NAMES))) > 0.5
        link_names = list(LINK_NAMES)
    q = rng.normal(size=(NUM_SAMPLES, 16))
    q[3, 2] = np.nan  # Bad samples must survive for the replay to count them.
    q[4, 0] = np.inf
    return NativeLog(
        t=t,
        joint_names=list(JOINT_NAMES),
        q=q,
        v=rng.normal(size=(NUM_SAMPLES, 16)),
        tau=rng.normal(size=(NUM_SAMPLES, 16)),
        torque_kind="external",
        X_PO_true=X_PO_true,
        X_PO_init=X_PO_init,
        contact_link_names=link_names,
        in_contact=in_contact,
        scenario="power_grasp",
        seed=1234,
    )


def log_arrays(log):
    """The arrays save_native_log writes for ``log``, as a dict to tamper with."""
    arrays = {
        "format": np.array(FORMAT_NAME),
        "format_version": np.array(FORMAT_VERSION),
        "scenario": np.array(log.scenario),
        "seed": np.array(log.seed),
        "t": log.t,
        "joint_names": np.array(log.joint_names),
        "q": log.q,
        "v": log.v,
        "tau": log.tau,
        "torque_kind": np.array(log.torque_kind),
        "X_PO_true": log.X_PO_true,
        "X_PO_init": log.X_PO_init,
        "contact_link_names": np.array(log.contact_link_names),
        "in_contact": log.in_contact,
    }
    return arrays


def write_raw(path, arrays):
    with open(path, "wb") as file:
        np.savez_compressed(file, **arrays)
    return path


def assert_logs_equal(actual, expected):
    for field in dc.fields(NativeLog):
        a, b = getattr(actual, field.name), getattr(expected, field.name)
        if isinstance(b, np.ndarray):
            assert isinstance(a, np.ndarray), field.name
            assert a.dtype == b.dtype and a.shape == b.shape, field.name
            # Bit-exact, NaN included.
            assert a.tobytes() == b.tobytes(), field.name
        else:
            assert a == b and type(a) is type(b), field.name


@pytest.mark.parametrize("with_truth", [True, False])
def test_round_trip_is_bit_exact(tmp_path, with_truth):
    log = make_log(with_truth)
    path = tmp_path / "log.npz"
    save_native_log(path, log)
    loaded = load_native_log(path)
    assert_logs_equal(loaded, log)
    if not with_truth:
        assert loaded.X_PO_true is None and loaded.X_PO_init is None
        assert loaded.in_contact is None and loaded.contact_link_names == []
    assert np.isnan(loaded.q[3, 2]) and np.isinf(loaded.q[4, 0])
    assert loaded.num_samples == NUM_SAMPLES and loaded.num_joints == 16


def test_file_holds_no_object_arrays_and_the_documented_keys(tmp_path):
    path = tmp_path / "log.npz"
    save_native_log(path, make_log())
    with np.load(path, allow_pickle=False) as archive:
        assert str(archive["format"]) == "drake_inhand.native_log"
        assert int(archive["format_version"]) == 1
        assert archive["joint_names"].dtype.kind == "U"
        assert archive["in_contact"].dtype == np.bool_
        for key in archive.files:
            assert archive[key].dtype != object, key


def test_save_writes_exactly_the_given_name(tmp_path):
    path = tmp_path / "run.log"
    save_native_log(path, make_log(with_truth=False))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.log"]
    load_native_log(path)


def test_missing_keys_are_listed(tmp_path):
    arrays = log_arrays(make_log())
    del arrays["tau"], arrays["seed"]
    path = write_raw(tmp_path / "log.npz", arrays)
    with pytest.raises(ValueError, match=r"log\.npz: missing required keys 'seed', 'tau'"):
        load_native_log(path)


def test_wrong_column_count_names_key_and_joints(tmp_path):
    arrays = log_arrays(make_log())
    arrays["tau"] = arrays["tau"][:, :15]
    path = write_raw(tmp_path / "log.npz", arrays)
    with pytest.raises(ValueError) as error:
        load_native_log(path)
    message = str(error.value)
    assert "log.npz: key 'tau' has 15 columns, the log has 16 joints" in message
    assert "joint_0, joint_1" in message


def test_wrong_row_count_names_key(tmp_path):
    arrays = log_arrays(make_log())
    arrays["X_PO_true"] = arrays["X_PO_true"][:-1]
    path = write_raw(tmp_path / "log.npz", arrays)
    with pytest.raises(ValueError, match="key 'X_PO_true' has 49 rows, the log has 50 samples"):
        load_native_log(path)


def test_wrong_dimensions_name_key(tmp_path):
    arrays = log_arrays(make_log())
    arrays["q"] = arrays["q"].reshape(-1)
    path = write_raw(tmp_path / "log.npz", arrays)
    with pytest.raises(ValueError, match="key 'q' has 1 dimensions"):
        load_native_log(path)


def test_unsupported_version_says_what_is_supported(tmp_path):
    arrays = log_arrays(make_log())
    arrays["format_version"] = np.array(2)
    path = write_raw(tmp_path / "log.npz", arrays)
    with pytest.raises(
        ValueError, match="format_version 2 is not supported.*reads format_version 1"
    ):
        load_native_log(path)


def test_other_npz_is_not_a_native_log(tmp_path):
    path = write_raw(tmp_path / "other.npz", {"x": np.zeros(3)})
    with pytest.raises(ValueError, match=r"other\.npz: not a drake_inhand\.native_log file"):
        load_native_log(path)


def test_truncated_file_names_the_file(tmp_path):
    path = tmp_path / "cut.npz"
    save_native_log(path, make_log())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"cut\.npz: not a readable \.npz native log"):
        load_native_log(path)


def test_corrupt_member_names_the_file(tmp_path):
    path = tmp_path / "corrupt.npz"
    save_native_log(path, make_log())
    data = bytearray(path.read_bytes())
    # Flip bytes in the middle of the compressed data; the zip directory stays intact.
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"corrupt\.npz"):
        load_native_log(path)


def test_text_file_is_not_a_zip(tmp_path):
    path = tmp_path / "notes.npz"
    path.write_text("t,q0,q1\n0.0,1.0,2.0\n")
    with pytest.raises(ValueError, match=r"notes\.npz: not an \.npz native log: not a zip"):
        load_native_log(path)


def test_empty_file_is_not_a_zip(tmp_path):
    path = tmp_path / "empty.npz"
    path.write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty\.npz: not an \.npz native log"):
        load_native_log(path)


def test_single_npy_array_is_refused(tmp_path):
    path = tmp_path / "array.npy"
    np.save(path, np.zeros(3))
    with pytest.raises(ValueError, match=r"array\.npy: is a single \.npy array"):
        load_native_log(path)


def test_missing_file_raises_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere.npz"):
        load_native_log(tmp_path / "nowhere.npz")


class _Exploding:
    """Unpickling this runs code; the loader must never do it."""

    def __reduce__(self):
        return (pytest.fail, ("the loader unpickled an object array",))


def test_object_array_is_refused_without_unpickling(tmp_path):
    arrays = log_arrays(make_log())
    names = np.empty(16, dtype=object)
    names[:] = [_Exploding()] * 16
    arrays["joint_names"] = names
    path = tmp_path / "pickled.npz"
    with open(path, "wb") as file:
        np.savez(file, allow_pickle=True, **arrays)
    # Make sure the file really holds a pickle that would run pytest.fail.
    with np.load(path, allow_pickle=True) as archive, pytest.raises(pytest.fail.Exception):
        archive["joint_names"]
    with pytest.raises(
        ValueError, match=r"pickled\.npz: key 'joint_names' holds a pickled object array"
    ):
        load_native_log(path)


def test_decreasing_time_names_the_first_bad_sample(tmp_path):
    arrays = log_arrays(make_log())
    arrays["t"] = arrays["t"].copy()
    arrays["t"][17] = arrays["t"][16] - 1e-4
    arrays["t"][30] = arrays["t"][29]
    path = write_raw(tmp_path / "log.npz", arrays)
    expected = (
        r"log\.npz: key 't' is not strictly increasing: "
        r"sample 17 \(t = 0\.5159 s\) is not after sample 16 \(t = 0\.516 s\)"
    )
    with pytest.raises(ValueError, match=expected):
        load_native_log(path)


def test_repeated_time_is_not_increasing(tmp_path):
    log = make_log()
    log.t[30] = log.t[29]
    with pytest.raises(ValueError, match="sample 30 .* is not after sample 29"):
        save_native_log(tmp_path / "log.npz", log)


def test_non_orthonormal_rotation_names_the_sample(tmp_path):
    arrays = log_arrays(make_log())
    arrays["X_PO_true"] = arrays["X_PO_true"].copy()
    arrays["X_PO_true"][8, :3, :3] *= 1.001
    path = write_raw(tmp_path / "log.npz", arrays)
    with pytest.raises(ValueError, match=r"key 'X_PO_true' sample 8: rotation block is not"):
        load_native_log(path)


def test_reflection_is_not_a_rotation(tmp_path):
    log = make_log()
    log.X_PO_init = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="field 'X_PO_init': rotation block is not"):
        save_native_log(tmp_path / "log.npz", log)


def test_rotation_within_tolerance_is_accepted(tmp_path):
    log = make_log()
    log.X_PO_true[5, :3, :3] *= 1.0 + 1e-8
    save_native_log(tmp_path / "log.npz", log)


def test_contact_names_without_contact_data_are_refused(tmp_path):
    arrays = log_arrays(make_log())
    del arrays["in_contact"]
    path = write_raw(tmp_path / "log.npz", arrays)
    with pytest.raises(ValueError, match="'contact_link_names' is present but 'in_contact'"):
        load_native_log(path)


def test_unknown_key_is_refused(tmp_path):
    arrays = log_arrays(make_log())
    arrays["tau_ext"] = arrays["tau"]
    path = write_raw(tmp_path / "log.npz", arrays)
    with pytest.raises(ValueError, match="unknown keys 'tau_ext'"):
        load_native_log(path)


def test_float_key_with_wrong_dtype_is_refused(tmp_path):
    arrays = log_arrays(make_log())
    arrays["v"] = arrays["v"].astype(np.int32)
    path = write_raw(tmp_path / "log.npz", arrays)
    with pytest.raises(ValueError, match="key 'v' has dtype int32; expected float64"):
        load_native_log(path)


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"torque_kind": "commanded"}, "field 'torque_kind' is 'commanded'"),
        ({"joint_names": JOINT_NAMES[:15] + ["joint_0"]}, "lists 'joint_0' more than once"),
        ({"t": np.zeros(0)}, "field 't' is empty"),
        ({"in_contact": np.zeros((NUM_SAMPLES, 4))}, "'in_contact' has dtype float64"),
        ({"contact_link_names": LINK_NAMES[:3]}, "'in_contact' has 4 columns"),
        ({"seed": 1.5}, "field 'seed' is 1.5"),
    ],
)
def test_save_refuses_bad_logs_and_writes_nothing(tmp_path, changes, message):
    log = dc.replace(make_log(), **changes)
    path = tmp_path / "bad.npz"
    with pytest.raises(ValueError, match=message):
        save_native_log(path, log)
    assert list(tmp_path.iterdir()) == []


def test_save_refuses_what_load_refuses(tmp_path):
    log = make_log()
    log.tau = log.tau[:, :15]
    with pytest.raises(ValueError, match=r"bad\.npz: field 'tau' has 15 columns, the log has 16"):
        save_native_log(tmp_path / "bad.npz", log)
