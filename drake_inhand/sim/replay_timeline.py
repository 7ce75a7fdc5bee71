"""The replay's clock for a log: long gaps shortened, and what the stamps say about the rate.

A log may hold a gap of hours or a year between two samples (a recorder paused, a clock
reset); stepping the estimator through it at its period would take hours and memory in
proportion. :func:`replay_timeline` shortens each gap longer than
:func:`longest_replayed_gap` to that length, says where and how long each was, and warns
when the sample rate is too low for the estimator's period or the stamps are very irregular.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from drake_inhand.logs.joint_log import JointLog
from drake_inhand.systems.sensors import STAMP_TOLERANCE

# A gap between two samples longer than GAP_PERIODS estimator periods, and than GAP_MIN_S,
# is replayed as that long (``replay_timeline``). The estimator takes any step longer than
# 1.5 periods as time unseen already (``filter_step.EXPECTED_STEP_FACTOR``: the pose
# covariance grows by Q_c dt, the reading screen does not judge it), so the shortened gap is
# still one; stepping through the whole gap would cost time and memory in proportion to its
# length (a year at 50 ms: 6e8 ticks) and grow the covariance without bound. 20 periods
# keep the limit far above the longest ordinary step (1.5 periods) at any period, and 1 s
# (the limit at the default 50 ms) above the short dropouts of a real recording, which are
# replayed as they are.
GAP_MIN_S = 1.0
GAP_PERIODS = 20

# Stamps are "very irregular" when the interquartile range of the sample intervals exceeds
# this fraction of their median: ±25 % jitter or one sample in ten dropped stay below it;
# intervals spread like a Poisson process's (IQR ≈ 1.6 × median) are far above it.
IRREGULAR_SPREAD = 0.5

# A median sample interval at least this long (s) suggests stamps in milliseconds read as
# seconds: joint logs of a hand are 100 Hz to a few kHz, which in ms read as 0.1–10 s; a
# real one slower than 2 Hz is rarer than a unit slip.
MILLISECONDS_HINT_INTERVAL_S = 0.5


def longest_replayed_gap(period: float) -> float:
    """The longest interval (s) between two samples that a replay at the estimator's
    ``period`` (s) steps through as it is: max(GAP_MIN_S, GAP_PERIODS × period)."""
    return max(GAP_MIN_S, GAP_PERIODS * period)


@dc.dataclass
class Gap:
    """A long gap between two samples of a log, shortened in the replay."""

    # Index in the log given to prepare_log of the sample before the gap.
    after_sample: int
    # That sample's stamp on the log's clock (s).
    log_time: float
    # The gap's length on the log's clock (s).
    length_s: float


@dc.dataclass
class ReplayTimeline:
    """The replay's clock for a prepared log at an estimator period.

    ``t`` (N,) are the stamps the source replays (s, on the origin of ``JointLog.t``): the
    log's own stamps up to the first long gap, then each run of samples between long gaps
    with its own intervals, starting the gap limit after the run before it ends;
    ``skipped`` (N,) is the time (s) skipped before each sample, 0 before the first gap
    (a sample's stamp in the log is ``t + skipped``, to the rounding at the log's times).
    """

    period: float
    t: np.ndarray
    skipped: np.ndarray
    gaps: list[Gap]
    # What replay_timeline found: the gaps, and a sample rate far from the period's needs.
    warnings: list[str]


def replay_timeline(log: JointLog, period: float, sample_indices: np.ndarray | None = None
                    ) -> ReplayTimeline:
    """The replay's clock for ``log`` at the estimator's ``period`` (s), and what it says
    about the log's stamps.

    Each interval between samples longer than :func:`longest_replayed_gap` is shortened to
    it (constant memory and the usual rate across a gap of a year), with a warning naming
    the longest gap (where, how long) and how many there are. Warnings also when the median
    sample interval is longer than ``period`` (the samples are too sparse for the estimator;
    a log stamped in ms read as s looks like that) and when the stamps are very irregular
    (:data:`IRREGULAR_SPREAD`). ``sample_indices`` (N,) name the samples in the messages
    (their index in the log as read; default: their index in ``log``).
    """
    t = np.asarray(log.t, dtype=float)
    indices = np.arange(len(t)) if sample_indices is None else np.asarray(sample_indices)
    intervals = np.diff(t)
    limit = longest_replayed_gap(period)
    long = intervals > limit
    warnings, gaps = [], []
    skipped = np.zeros(len(t))
    replay_t = t
    if long.any():
        # Each run of samples between long gaps keeps its own intervals, computed from its
        # first stamp (exact for nearby doubles, also at 1e9 s), and starts `limit` after
        # the run before it ends.
        starts = np.r_[0, np.flatnonzero(long) + 1]
        ends = np.r_[starts[1:] - 1, len(t) - 1]
        run_starts = t[0] + np.r_[0.0, np.cumsum(t[ends[:-1]] - t[starts[:-1]] + limit)]
        run = np.cumsum(np.r_[0, long])
        replay_t = run_starts[run] + (t - t[starts][run])
        replay_t[:starts[1]] = t[:starts[1]]
        skipped = t - replay_t
        gaps = [Gap(int(indices[k]), log.time_offset + float(t[k]), float(intervals[k]))
                for k in np.flatnonzero(long)]
        longest = max(gaps, key=lambda gap: gap.length_s)
        place = (f"{longest.length_s:.6g} s after sample {longest.after_sample} (t = "
                 f"{longest.log_time:.6f} s on the log's clock)")
        limit_text = (f"the replay's limit of {limit:g} s (max({GAP_MIN_S:g} s, "
                      f"{GAP_PERIODS} estimator periods of {period:g} s))")
        what = (f"{len(gaps)} gaps between samples are longer than {limit_text}, the longest "
                f"{place}; the replay skips each to {limit:g} s ({float(skipped[-1]):.6g} s "
                f"in all)" if len(gaps) > 1 else
                f"a gap of {place} is longer than {limit_text}; the replay skips it to "
                f"{limit:g} s")
        warnings.append(f"{log.source}: {what}, which the estimator takes as time unseen")
    if len(intervals):
        median = float(np.median(intervals))
        if median > period + STAMP_TOLERANCE:
            hint = (f"; if the stamps are in milliseconds, the log is {1e3 / median:.6g} Hz: "
                    f"convert them to seconds" if median >= MILLISECONDS_HINT_INTERVAL_S else "")
            warnings.append(
                f"{log.source}: the samples are {1 / median:.6g} Hz (median interval "
                f"{median:.6g} s), sparser than the estimator's period of {period:g} s: each "
                f"step spans more than a period, so the estimator sees the motion coarsely"
                f"{hint}")
        if len(intervals) >= 2:
            q25, q75 = np.percentile(intervals, [25, 75])
            if q75 - q25 > IRREGULAR_SPREAD * median:
                warnings.append(
                    f"{log.source}: the stamps are very irregular: the sample intervals' "
                    f"interquartile range is {q25:.6g} to {q75:.6g} s around a median of "
                    f"{median:.6g} s (more than {IRREGULAR_SPREAD:g} × the median); each "
                    f"estimator tick takes the newest sample before it")
    return ReplayTimeline(period, replay_t, skipped, gaps, warnings)
