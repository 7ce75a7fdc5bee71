"""LogReplaySource: a log's joint samples as a Drake source, at the log's own time stamps."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_inhand.systems.sensors import STAMP_TOLERANCE


class LogReplaySource(LeafSystem):
    """Outputs sample k of the log (q, v, τ and its stamp) from its time until the next one.

    Simulation time 0 is the log's first sample; ``sample_time`` is the sample's stamp on
    that clock, so a consumer stepping faster than the log sees a repeated stamp rather than
    an invented sample. Timing may be irregular; the stamps must increase strictly. The
    source replays the stamps it is given: a diagram stepping at a period steps through a
    long gap tick by tick, so ``sim.replay`` gives it a timeline with long gaps shortened
    (``sim.replay_timeline``), and a source holding samples with NaN hands them on as they
    are (``prepare_log`` drops them first, so that a tick takes the newest good one).

    .. pydrake_system::
        name: LogReplaySource
        output_ports:
        - q
        - v
        - tau
        - sample_time
        - X_PO_true (only when the log has truth)

    Parameters
    ----------
    t : (N,) stamps in s on the log's clock; q, v, tau : (N, m) in model joint order.
    X_PO_true : (N, 4, 4) true object pose in the palm frame, optional.
    """

    def __init__(self, t, q, v, tau, X_PO_true=None):
        super().__init__()
        t = np.asarray(t, dtype=float)
        if t.ndim != 1 or len(t) == 0 or not np.all(np.diff(t) > 0) or not np.isfinite(t).all():
            raise ValueError("LogReplaySource: t must be finite and strictly increasing")
        self._t0 = float(t[0])
        self._t = t - self._t0
        self._data = {name: np.asarray(value, dtype=float)
                      for name, value in (("q", q), ("v", v), ("tau", tau))}
        m = self._data["q"].shape[1]
        for name, value in self._data.items():
            if value.shape != (len(t), m):
                raise ValueError(f"LogReplaySource: {name} has shape {value.shape}, "
                                 f"expected ({len(t)}, {m})")
        ticket = {self.time_ticket()}
        for name in self._data:
            self.DeclareVectorOutputPort(
                name, m, lambda context, output, name=name: output.SetFromVector(
                    self._data[name][self.sample_index(context.get_time())]),
                prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort(
            "sample_time", 1, lambda context, output: output.SetAtIndex(
                0, self._t[self.sample_index(context.get_time())]),
            prerequisites_of_calc=ticket)
        if X_PO_true is not None:
            X = np.asarray(X_PO_true, dtype=float).reshape(len(t), 16)
            self.DeclareVectorOutputPort(
                "X_PO_true", 16, lambda context, output: output.SetFromVector(
                    X[self.sample_index(context.get_time())]),
                prerequisites_of_calc=ticket)

    @property
    def start_time(self) -> float:
        """The log-clock time (s) of simulation time 0: the first sample's stamp."""
        return self._t0

    def time_span(self) -> tuple[float, float]:
        """(first, last) sample stamp in s on the log's clock."""
        return self._t0, self._t0 + float(self._t[-1])

    @property
    def duration(self) -> float:
        """Simulation time (s) from the first sample to the last."""
        return float(self._t[-1])

    @property
    def num_samples(self) -> int:
        return len(self._t)

    def sample_index(self, time: float) -> int:
        """The last sample at or before simulation time ``time`` (the first before it)."""
        k = int(np.searchsorted(self._t, time + STAMP_TOLERANCE, side="right")) - 1
        return max(k, 0)
