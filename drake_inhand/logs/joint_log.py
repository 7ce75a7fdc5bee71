"""JointLog: what every importer returns and the replay consumes.

A log of joint measurements in the log's own joint order and clock, with what the importer
noticed on the way (``warnings``). Columns a sample lacks (a joint missing from a message,
an empty velocity array) are NaN: the estimator rejects and counts such samples, the
importer's warning says how many. A field absent from the whole log is ``None``.

Frames: O object, P palm (monogram notation). Units: s, rad, rad/s, N·m, m.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from drake_inhand.estimation.estimator_config import TORQUE_KINDS
from drake_inhand.logs.native import NativeLog


@dc.dataclass(eq=False)
class JointLog:
    """Joint samples from one log file (and topic or channel).

    Attributes
    ----------
    source : where the samples came from, e.g. ``run.bag, topic /joint_states``.
    t : (N,) sample times in s, strictly increasing, from ``time_offset`` on the log's clock.
    time_offset : the log-clock time (s) of t = 0. Importers of Unix-time stamps subtract
        the first stamp in integer ns (µs) first: at 1.7e9 s a double resolves only 2.4e-7 s.
    joint_names : (m) names of the columns; an LCM log without names uses "0", "1", …
    q : (N, m) joint positions (rad).
    v : (N, m) joint velocities (rad/s), or None when no sample has any.
    tau : (N, m) joint torques (N·m) of kind ``torque_kind``, or None when no sample has any.
    torque_kind : "actuator" (net actuator torque) or "external" (caused by contacts).
    X_PO_true : (N, 4, 4) true object pose in the palm frame, or None.
    X_PO_init : (4, 4) initial ("vision") estimate of X_PO, or None.
    contact_link_names, in_contact : true contact state per link, or [] and None.
    scenario : the scenario the log names (native logs), "" otherwise.
    warnings : what the importer found and how it dealt with it, one sentence each.
    indexed : True when joint_names are indices (the log has no names).
    """

    source: str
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
    warnings: list[str] = dc.field(default_factory=list)
    indexed: bool = False
    time_offset: float = 0.0

    def __post_init__(self):
        if self.torque_kind not in TORQUE_KINDS:
            raise ValueError(f"{self.source}: torque kind {self.torque_kind!r}; expected one of "
                             f"{', '.join(TORQUE_KINDS)}")
        n, m = len(self.t), len(self.joint_names)
        for name in ("q", "v", "tau"):
            value = getattr(self, name)
            if value is not None and np.shape(value) != (n, m):
                raise ValueError(f"{self.source}: {name} has shape {np.shape(value)}, expected "
                                 f"({n}, {m}) for {n} samples of {m} joints")

    @property
    def num_samples(self) -> int:
        return len(self.t)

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


def from_native(log: NativeLog, source: str) -> JointLog:
    """A native log (already validated by ``load_native_log``) as a JointLog."""
    return JointLog(source=source, t=log.t, joint_names=list(log.joint_names), q=log.q,
                    v=log.v, tau=log.tau, torque_kind=log.torque_kind,
                    X_PO_true=log.X_PO_true, X_PO_init=log.X_PO_init,
                    contact_link_names=list(log.contact_link_names),
                    in_contact=log.in_contact, scenario=log.scenario)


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
