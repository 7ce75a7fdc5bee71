"""The log dataclasses: the samples every log holds, and JointLog, what the replay consumes.

:class:`LogSamples` holds the fields a log of joint measurements carries whatever its source:
the samples, their joint names, and the truth a simulated run adds. :class:`JointLog` is what
every importer returns and the replay consumes; the native format's
:class:`~drake_inhand.logs.native.NativeLog` is the same samples with the run's seed.

Columns a sample lacks (a joint missing from a message, an empty velocity array) are NaN: the
replay drops such samples (``sim.replay.prepare_log``, which counts them), the importer's
warning says how many. A field absent from the whole log is ``None``.

Frames: O object, P palm (monogram notation). Units: s, rad, rad/s, N·m, m.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from drake_inhand.estimation.estimator_config import TORQUE_KINDS


@dc.dataclass(eq=False)
class LogSamples:
    """Joint samples and (optionally) truth, in the log's joint order and clock.

    Attributes
    ----------
    t : (N,) sample times in s, strictly increasing.
    joint_names : (m) names of the columns of q, v and tau.
    q : (N, m) joint positions (rad).
    v : (N, m) joint velocities (rad/s), or None when no sample has any.
    tau : (N, m) joint torques (N·m) of kind ``torque_kind``, or None when no sample has any.
    torque_kind : "actuator" (net actuator torque, what a real Allegro reports) or
        "external" (joint torque caused by contacts, what a DLR torque sensor reports after
        model compensation).
    X_PO_true : (N, 4, 4) true pose of the object frame O in the palm frame P per sample,
        ``[[R_PO, p_PO], [0, 0, 0, 1]]`` with p_PO in m, or None.
    X_PO_init : (4, 4) initial ("vision") estimate of X_PO, or None.
    contact_link_names : (L) links whose true contact state ``in_contact`` records; empty
        when ``in_contact`` is None.
    in_contact : (N, L) bool true contact state per sample and link (from a simulator), or
        None.
    scenario : the scenario that produced the log, "" when none did.
    """

    t: np.ndarray
    joint_names: list[str]
    q: np.ndarray
    v: np.ndarray | None
    tau: np.ndarray | None
    torque_kind: str = "actuator"
    X_PO_true: np.ndarray | None = None
    X_PO_init: np.ndarray | None = None
    contact_link_names: list[str] = dc.field(default_factory=list)
    in_contact: np.ndarray | None = None
    scenario: str = ""

    @property
    def num_samples(self) -> int:
        """N."""
        return len(self.t)

    @property
    def num_joints(self) -> int:
        """m."""
        return len(self.joint_names)


@dc.dataclass(eq=False)
class JointLog(LogSamples):
    """Joint samples from one log file (and topic or channel), as an importer read them.

    The fields of :class:`LogSamples`, checked on construction (torque kind; shapes of q, v,
    tau against t and joint_names), the torque kind optional, and the keyword-only fields
    from ``source`` on:

    Attributes
    ----------
    torque_kind : "actuator" or "external" as in :class:`LogSamples`, or None (the default)
        when the log does not say what its torques are (ROS bags, LCM logs): the replay then
        takes the kind of its estimation setup.
    source : where the samples came from, e.g. ``run.bag, topic /joint_states``.
    warnings : what the importer found and how it dealt with it, one sentence each.
    indexed : True when joint_names are indices (an LCM log without names uses "0", "1", …).
    time_offset : the log-clock time (s) of t = 0; t counts from it. Importers of Unix-time
        stamps subtract the first stamp in integer ns (µs) first: at 1.7e9 s a double
        resolves only 2.4e-7 s.
    """

    torque_kind: str | None = None
    source: str = dc.field(kw_only=True)
    warnings: list[str] = dc.field(default_factory=list, kw_only=True)
    indexed: bool = dc.field(default=False, kw_only=True)
    time_offset: float = dc.field(default=0.0, kw_only=True)

    def __post_init__(self):
        if self.torque_kind is not None and self.torque_kind not in TORQUE_KINDS:
            raise ValueError(f"{self.source}: torque kind {self.torque_kind!r}; expected one of "
                             f"{', '.join(TORQUE_KINDS)} (or None: the log does not say)")
        n, m = len(self.t), len(self.joint_names)
        for name in ("q", "v", "tau"):
            value = getattr(self, name)
            if value is not None and np.shape(value) != (n, m):
                raise ValueError(f"{self.source}: {name} has shape {np.shape(value)}, expected "
                                 f"({n}, {m}) for {n} samples of {m} joints")

    @property
    def time_span(self) -> tuple[float, float]:
        """(first, last) sample time in s on the log's clock."""
        return self.time_offset + float(self.t[0]), self.time_offset + float(self.t[-1])

    def rows(self, keep: np.ndarray) -> JointLog:
        """The log restricted to the samples where ``keep`` (bool (N,)) holds."""
        def pick(array):
            return None if array is None else array[keep]
        return dc.replace(self, t=self.t[keep], q=self.q[keep], v=pick(self.v),
                          tau=pick(self.tau), X_PO_true=pick(self.X_PO_true),
                          in_contact=pick(self.in_contact), warnings=list(self.warnings))


def from_native(log: LogSamples, source: str) -> JointLog:
    """The samples of ``log`` (e.g. a NativeLog) as a JointLog read from ``source``.

    Arrays are shared, name lists copied.
    """
    fields = {field.name: getattr(log, field.name) for field in dc.fields(LogSamples)}
    fields["joint_names"] = list(log.joint_names)
    fields["contact_link_names"] = list(log.contact_link_names)
    return JointLog(source=source, **fields)


def monotonic_samples(t: np.ndarray, source: str, what: str = "sample"
                      ) -> tuple[np.ndarray, list[str]]:
    """Which samples keep time moving forward, and what was skipped.

    A filter step needs a later time than the one before: a sample whose time is not finite,
    repeats the last kept one or goes back before it is skipped, and counted in a warning
    naming the first of each kind.

    Returns
    -------
    keep : (N,) bool; warnings : list of str (empty when every sample is kept).
    """
    t = np.asarray(t)
    keep = np.zeros(len(t), bool)
    repeated, backwards, invalid = [], [], []
    last = -np.inf
    for k, time in enumerate(t):
        if not np.isfinite(float(time)):
            invalid.append(k)
        elif time == last:
            repeated.append(k)
        elif time < last:
            backwards.append(k)
        else:
            keep[k], last = True, time
    warnings = []
    if invalid:
        warnings.append(f"{source}: {len(invalid)} {what}s have a non-finite time stamp "
                        f"(first: {what} {invalid[0]}); skipped")
    if repeated:
        k = repeated[0]
        warnings.append(f"{source}: {len(repeated)} {what}s repeat the time stamp of the "
                        f"{what} before (first: {what} {k}); skipped")
    if backwards:
        k = backwards[0]
        before = int(np.flatnonzero(keep[:k])[-1])
        warnings.append(f"{source}: {len(backwards)} {what}s have a time stamp before an "
                        f"earlier {what}'s (first: {what} {k}, before {what} {before}); "
                        f"skipped")
    return keep, warnings
