"""The native log format: what ``drake-inhand simulate --log FILE.npz`` writes.

A native log is a NumPy ``.npz`` archive (a zip of ``.npy`` arrays, written with
``numpy.savez_compressed``). It never holds object arrays, so it loads with
``numpy.load(path, allow_pickle=False)`` and no pickled code is ever run. Strings are NumPy
unicode arrays (dtype ``<U…``). N is the number of samples, m the number of joints, L the
number of links whose true contact state is recorded. All quantities are SI: seconds, radians,
metres, N·m.

Format version 1
----------------

====================== ======= ========= ===========================================================
key                    dtype   shape     meaning
====================== ======= ========= ===========================================================
``format``             unicode ()        always ``"drake_inhand.native_log"``
``format_version``     int64   ()        ``1``
``scenario``           unicode ()        name of the scenario that produced the log
``seed``               int64   ()        random seed of the run (sensor noise, ...)
``t``                  float64 (N,)      sample times in s, strictly increasing, finite
``joint_names``        unicode (m,)      joint names, unique, in the column order of q, v, tau
``q``                  float64 (N, m)    measured joint positions in rad
``v``                  float64 (N, m)    measured joint velocities in rad/s
``tau``                float64 (N, m)    measured joint torques in N·m, of kind ``torque_kind``
``torque_kind``        unicode ()        ``"actuator"``: net actuator torque (what a real Allegro
                                         reports); ``"external"``: joint torque caused by contacts
                                         (what a DLR torque sensor reports after model compensation)
``X_PO_true``          float64 (N, 4, 4) optional: true pose of the object frame O in the palm
                                         frame P at each sample, a homogeneous transform
                                         ``[[R_PO, p_PO], [0, 0, 0, 1]]`` with p_PO in m
``X_PO_init``          float64 (4, 4)    optional: the initial ("vision") estimate of X_PO, same
                                         frames and layout
``contact_link_names`` unicode (L,)      optional, with ``in_contact``: unique names of the hand
                                         links whose true contact state is recorded
``in_contact``         bool    (N, L)    optional, with ``contact_link_names``: true when the
                                         simulator reports a non-zero contact force on the link at
                                         that sample
====================== ======= ========= ===========================================================

Rules checked on save and on load (a ``ValueError`` names the file, the key and what was
expected):

- every required key present, no unknown key, dtypes and shapes as above;
- ``t`` finite and strictly increasing (the error names the first bad sample);
- each rotation block of ``X_PO_true`` and ``X_PO_init`` orthonormal with determinant +1
  (tolerance 1e-6), bottom row ``[0, 0, 0, 1]``, all entries finite;
- ``contact_link_names`` and ``in_contact`` both present or both absent.

Measurements ``q``, ``v`` and ``tau`` may hold NaN or infinity: a replay must see and count bad
samples, so they are not rejected here.

An absent optional key is ``None`` in :class:`NativeLog` (``contact_link_names`` is then
``[]``); a log without truth (e.g. converted from a real hand's recording) omits them.
"""

import dataclasses as dc
import os

import numpy as np

from drake_inhand.estimation.estimator_config import TORQUE_KINDS
from drake_inhand.logs.atomic_files import atomic_output
from drake_inhand.logs.joint_log import LogSamples
from drake_inhand.logs.npz_archive import (
    open_npz,
    read_float_array,
    read_integer,
    read_raw,
    read_string,
    read_string_list,
    string_array,
)

FORMAT_NAME = "drake_inhand.native_log"
"""Value of the ``format`` key."""

FORMAT_VERSION = 1
"""Version written by :func:`save_native_log`."""

SUPPORTED_VERSIONS = (1,)
"""Versions :func:`load_native_log` reads."""

MAX_SEED = 2**63 - 1
"""Largest seed a log stores: the key ``seed`` is int64."""


ROTATION_TOLERANCE = 1e-6
"""Largest allowed entry of ``|R^T R - I|``, ``|det R - 1|`` and of the bottom-row error."""

_REQUIRED_KEYS = (
    "format",
    "format_version",
    "scenario",
    "seed",
    "t",
    "joint_names",
    "q",
    "v",
    "tau",
    "torque_kind",
)
_OPTIONAL_KEYS = ("X_PO_true", "X_PO_init", "contact_link_names", "in_contact")


@dc.dataclass(eq=False)
class NativeLog(LogSamples):
    """One run's measurements and (optionally) truth; see the module docstring for the format.

    The fields of :class:`~drake_inhand.logs.joint_log.LogSamples` (``v`` and ``tau`` are
    required by the format) and:

    Attributes
    ----------
    seed : int
        Random seed of the run.
    """

    seed: int = 0


def save_native_log(path, log):
    """Validate ``log`` and write it to ``path`` (exactly that name; no suffix is added;
    the folder is created if missing).

    The file is written to a temporary beside ``path`` and renamed over it
    (:func:`~drake_inhand.logs.atomic_files.atomic_output`), so an existing file is only
    ever replaced whole, and an interrupted save (an exception, or ``SystemExit`` from a
    signal handler) removes its temporary and leaves ``path`` as it was.

    Raises
    ------
    ValueError
        If ``log`` breaks a rule of the format; the message names ``path`` and the field.
    """
    where = os.fspath(path)
    log = _checked(log, where, source="field")
    if not -(MAX_SEED + 1) <= log.seed <= MAX_SEED:
        raise ValueError(f"{where}: field 'seed' is {log.seed}; expected an integer that fits "
                         f"in int64 (-2**63 ≤ seed ≤ {MAX_SEED})")
    arrays = {
        "format": np.array(FORMAT_NAME),
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "scenario": np.array(log.scenario, dtype=str),
        "seed": np.array(log.seed, dtype=np.int64),
        "t": log.t,
        "joint_names": string_array(log.joint_names),
        "q": log.q,
        "v": log.v,
        "tau": log.tau,
        "torque_kind": np.array(log.torque_kind, dtype=str),
    }
    if log.X_PO_true is not None:
        arrays["X_PO_true"] = log.X_PO_true
    if log.X_PO_init is not None:
        arrays["X_PO_init"] = log.X_PO_init
    if log.in_contact is not None:
        arrays["contact_link_names"] = string_array(log.contact_link_names)
        arrays["in_contact"] = log.in_contact
    with atomic_output(where) as temporary, open(temporary, "wb") as file:
        np.savez_compressed(file, **arrays)


def load_native_log(path):
    """Read and validate a native log.

    Returns
    -------
    log : NativeLog
        Arrays as float64 (``in_contact`` bool), names as ``list[str]``.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If the file is not a readable ``.npz`` archive, is not a native log, has an
        unsupported version, or breaks a rule of the format. The message names the file and
        the key.
    """
    where = os.fspath(path)
    with open_npz(where, "native log") as archive:
        keys = set(archive.files)
        for key in ("format", "format_version"):
            if key not in keys:
                raise ValueError(
                    f"{where}: not a {FORMAT_NAME} file: key '{key}' is missing "
                    f"(keys present: {_quoted(sorted(keys))})"
                )
        format_name = read_string(archive, "format", where)
        if format_name != FORMAT_NAME:
            raise ValueError(f"{where}: key 'format' is {format_name!r}; expected {FORMAT_NAME!r}")
        version = read_integer(archive, "format_version", where)
        if version not in SUPPORTED_VERSIONS:
            raise ValueError(
                f"{where}: format_version {version} is not supported; this version of "
                f"drake_inhand reads format_version {_or_list(SUPPORTED_VERSIONS)}"
            )
        missing = [key for key in _REQUIRED_KEYS if key not in keys]
        if missing:
            raise ValueError(
                f"{where}: missing required keys {_quoted(missing)} "
                f"(keys present: {_quoted(sorted(keys))})"
            )
        unknown = sorted(keys - set(_REQUIRED_KEYS) - set(_OPTIONAL_KEYS))
        if unknown:
            raise ValueError(
                f"{where}: unknown keys {_quoted(unknown)}; format_version {version} defines "
                f"{_quoted(_REQUIRED_KEYS + _OPTIONAL_KEYS)}"
            )
        if ("contact_link_names" in keys) != ("in_contact" in keys):
            present, absent = (
                ("contact_link_names", "in_contact")
                if "contact_link_names" in keys
                else ("in_contact", "contact_link_names")
            )
            raise ValueError(f"{where}: key '{present}' is present but '{absent}' is missing")

        def optional(key, read=read_float_array):
            return read(archive, key, where) if key in keys else None

        log = NativeLog(
            t=read_float_array(archive, "t", where),
            joint_names=read_string_list(archive, "joint_names", where),
            q=read_float_array(archive, "q", where),
            v=read_float_array(archive, "v", where),
            tau=read_float_array(archive, "tau", where),
            torque_kind=read_string(archive, "torque_kind", where),
            X_PO_true=optional("X_PO_true"),
            X_PO_init=optional("X_PO_init"),
            contact_link_names=optional("contact_link_names", read_string_list) or [],
            # The dtype (bool) is checked with the shapes below.
            in_contact=optional("in_contact", read_raw),
            scenario=read_string(archive, "scenario", where),
            seed=read_integer(archive, "seed", where),
        )
    return _checked(log, where, source="key")


# --- Validation shared by save and load --------------------------------------------------


def _checked(log, where, source):
    """A copy of ``log`` with normalised types, or ``ValueError`` naming ``where``.

    ``source`` is ``"key"`` (loading) or ``"field"`` (saving), used in the messages.
    """
    if not isinstance(log, NativeLog):
        raise ValueError(f"{where}: expected a NativeLog, got {type(log).__name__}")

    def name(key):
        return f"{where}: {source} '{key}'"

    scenario = _as_str(log.scenario, name("scenario"))
    torque_kind = _as_str(log.torque_kind, name("torque_kind"))
    if torque_kind not in TORQUE_KINDS:
        raise ValueError(
            f"{name('torque_kind')} is {torque_kind!r}; expected one of {_quoted(TORQUE_KINDS)}"
        )
    if isinstance(log.seed, bool) or not isinstance(log.seed, (int, np.integer)):
        raise ValueError(f"{name('seed')} is {log.seed!r}; expected an integer")
    seed = int(log.seed)

    t = _as_float_array(log.t, name("t"), ndim=1)
    num_samples = t.shape[0]
    if num_samples == 0:
        raise ValueError(f"{name('t')} is empty; a log needs at least one sample")
    _check_times(t, name("t"))

    joint_names = _as_names(log.joint_names, name("joint_names"))
    if not joint_names:
        raise ValueError(f"{name('joint_names')} is empty; a log needs at least one joint")
    num_joints = len(joint_names)

    measurements = {}
    for key in ("q", "v", "tau"):
        array = _as_float_array(getattr(log, key), name(key), ndim=2)
        _check_rows(array, num_samples, name(key), source)
        if array.shape[1] != num_joints:
            raise ValueError(
                f"{name(key)} has {array.shape[1]} columns, the log has {num_joints} joints "
                f"({source} 'joint_names': {', '.join(joint_names)})"
            )
        measurements[key] = array

    X_PO_true = None
    if log.X_PO_true is not None:
        X_PO_true = _as_float_array(log.X_PO_true, name("X_PO_true"), ndim=3)
        _check_rows(X_PO_true, num_samples, name("X_PO_true"), source)
        if X_PO_true.shape[1:] != (4, 4):
            raise ValueError(
                f"{name('X_PO_true')} has shape {X_PO_true.shape}; expected "
                f"({num_samples}, 4, 4): one homogeneous transform per sample"
            )
        _check_transforms(X_PO_true, name("X_PO_true"))

    X_PO_init = None
    if log.X_PO_init is not None:
        X_PO_init = _as_float_array(log.X_PO_init, name("X_PO_init"), ndim=2)
        if X_PO_init.shape != (4, 4):
            raise ValueError(f"{name('X_PO_init')} has shape {X_PO_init.shape}; expected (4, 4)")
        _check_transforms(X_PO_init[np.newaxis], name("X_PO_init"), single=True)

    contact_link_names = _as_names(log.contact_link_names, name("contact_link_names"))
    in_contact = None
    if log.in_contact is None:
        if contact_link_names:
            raise ValueError(
                f"{name('contact_link_names')} lists {len(contact_link_names)} links but "
                f"'in_contact' is None; give both or neither"
            )
    else:
        in_contact = np.asarray(log.in_contact)
        if in_contact.dtype != np.bool_:
            raise ValueError(f"{name('in_contact')} has dtype {in_contact.dtype}; expected bool")
        if in_contact.ndim != 2:
            raise ValueError(
                f"{name('in_contact')} has shape {in_contact.shape}; expected "
                f"({num_samples}, {len(contact_link_names)}) (samples, contact links)"
            )
        _check_rows(in_contact, num_samples, name("in_contact"), source)
        if in_contact.shape[1] != len(contact_link_names):
            raise ValueError(
                f"{name('in_contact')} has {in_contact.shape[1]} columns, the log has "
                f"{len(contact_link_names)} contact links ({source} 'contact_link_names': "
                f"{', '.join(contact_link_names)})"
            )

    return NativeLog(
        t=t,
        joint_names=joint_names,
        torque_kind=torque_kind,
        X_PO_true=X_PO_true,
        X_PO_init=X_PO_init,
        contact_link_names=contact_link_names,
        in_contact=in_contact,
        scenario=scenario,
        seed=seed,
        **measurements,
    )


def _as_str(value, name):
    if not isinstance(value, str):
        raise ValueError(f"{name} is {value!r}; expected a string")
    return value


def _as_names(values, name):
    if isinstance(values, str) or not all(isinstance(value, str) for value in values):
        raise ValueError(f"{name} is {values!r}; expected a list of strings")
    names = list(values)
    if any(not value for value in names):
        raise ValueError(f"{name} contains an empty name")
    duplicates = sorted({value for value in names if names.count(value) > 1})
    if duplicates:
        raise ValueError(f"{name} lists {_quoted(duplicates)} more than once")
    return names


def _as_float_array(value, name, ndim):
    array = np.asarray(value)
    if array.dtype.kind not in "fiu":
        raise ValueError(f"{name} has dtype {array.dtype}; expected float64")
    if array.ndim != ndim:
        raise ValueError(
            f"{name} has {array.ndim} dimensions (shape {array.shape}); expected {ndim}"
        )
    return np.array(array, dtype=np.float64)


def _check_rows(array, num_samples, name, source):
    if array.shape[0] != num_samples:
        raise ValueError(
            f"{name} has {array.shape[0]} rows, the log has {num_samples} samples ({source} 't')"
        )


def _check_times(t, name):
    finite = np.isfinite(t)
    if not np.all(finite):
        index = int(np.flatnonzero(~finite)[0])
        raise ValueError(
            f"{name}: sample {index} has time {float(t[index])}; expected a finite time"
        )
    steps = np.diff(t)
    if np.any(steps <= 0):
        index = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise ValueError(
            f"{name} is not strictly increasing: sample {index} (t = {float(t[index])!r} s) is "
            f"not after sample {index - 1} (t = {float(t[index - 1])!r} s)"
        )


def _check_transforms(X, name, single=False):
    """Check that each ``X[i]`` (4, 4) is a rigid transform; name the first bad sample."""

    def label(index):
        return name if single else f"{name} sample {index}"

    finite = np.all(np.isfinite(X), axis=(1, 2))
    if not np.all(finite):
        index = int(np.flatnonzero(~finite)[0])
        raise ValueError(f"{label(index)} has non-finite entries; expected a rigid transform")
    bottom_error = np.max(np.abs(X[:, 3, :] - [0.0, 0.0, 0.0, 1.0]), axis=1)
    if np.any(bottom_error > ROTATION_TOLERANCE):
        index = int(np.flatnonzero(bottom_error > ROTATION_TOLERANCE)[0])
        raise ValueError(
            f"{label(index)} has bottom row {X[index, 3].tolist()}; expected [0, 0, 0, 1]"
        )
    R = X[:, :3, :3]
    orthonormality_error = np.max(np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)), axis=(1, 2))
    determinant_error = np.abs(np.linalg.det(R) - 1.0)
    bad = (orthonormality_error > ROTATION_TOLERANCE) | (determinant_error > ROTATION_TOLERANCE)
    if np.any(bad):
        index = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"{label(index)}: rotation block is not a rotation matrix "
            f"(max |R^T R - I| = {orthonormality_error[index]:.3g}, "
            f"det R = {np.linalg.det(R[index]):.9g}; tolerance {ROTATION_TOLERANCE:g})"
        )


def _quoted(names):
    return ", ".join(f"'{name}'" for name in names)


def _or_list(values):
    return " or ".join(str(value) for value in values)
