"""Logs that are damaged, hostile or odd, and what loading and replay do with them (issue 37).

Zip bombs are refused from what the archive declares, before any data is read; samples with
NaN are dropped so that each estimator tick takes the newest good sample; a long gap in the
stamps is skipped with a warning naming it; a sample rate too low for the estimator is a
warning; a log's scenario string is never a path that replay loads. Each error is one line
naming the file and the key, sample or gap, and no input file changes.
"""

import copy
import dataclasses as dc
import io
import json
import time
import tracemalloc
import zipfile

import numpy as np
import pytest

from drake_inhand.cli import main
from drake_inhand.logs import npz_archive
from drake_inhand.logs.joint_log import from_native
from drake_inhand.logs.native import load_native_log, save_native_log
from drake_inhand.logs.open_log import open_log
from drake_inhand.logs.rosbag import load_joint_state_bag
from drake_inhand.logs.trajectory_files import write_tum
from drake_inhand.logs.writers import joint_state_messages, write_ros1_bag
from drake_inhand.model import resources
from drake_inhand.sim.replay import (
    PreparedLog,
    prepare_log,
    replay_scenario_name,
    run_replay,
)
from drake_inhand.sim.replay_timeline import longest_replayed_gap
from drake_inhand.sim.scenario import load_scenario

SCENARIO = "power_grasp"
PERIOD = 0.05  # power_grasp's estimator period (s); the shipped log is 1 kHz


@pytest.fixture(scope="module")
def scenario():
    name, loaded = load_scenario(SCENARIO)
    assert name == SCENARIO and loaded.estimator.period == PERIOD
    return loaded


@pytest.fixture(scope="module")
def sample_log():
    """The shipped 0.6 s power grasp log (601 samples at 1 kHz) as a NativeLog."""
    return load_native_log(resources.SAMPLE_LOG)


def snapshot(path):
    return path.read_bytes(), path.stat().st_mtime_ns


def assert_one_line(message, *parts):
    assert "\n" not in message and "Traceback" not in message, message
    for part in parts:
        assert part in message, (part, message)


def replay(scenario, log, **options):
    prepared = prepare_log(log, list(log.joint_names), **options)
    return prepared, run_replay(SCENARIO, copy.deepcopy(scenario), prepared, progress=False)


# --- Zip bombs and forged headers ------------------------------------------------------------


def npy_bytes(array):
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def npy_header(shape, descr="<f8"):
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buffer, {"descr": descr, "fortran_order": False, "shape": shape})
    return buffer.getvalue()


def test_a_member_declaring_32_gib_is_refused_unread(tmp_path):
    """The zip directory says a member inflates to 32 GiB (a 33 MB bomb's claim); the file
    is 200 bytes. Refused from the directory: no data is inflated, no memory taken."""
    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("t.npy", npy_bytes(np.zeros(3)))
        archive.writestr("q.npy", npy_bytes(np.zeros(10)))
        archive.filelist[-1].file_size = 32 * 2**30  # declared, never written
    before = snapshot(path)
    assert path.stat().st_size < 1000
    tracemalloc.start()
    started = time.perf_counter()
    with pytest.raises(ValueError) as error:
        load_native_log(path)
    elapsed = time.perf_counter() - started
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert_one_line(str(error.value), f"{path}: the archive", "declares 32.0 GiB",
                    "key 'q': 32.0 GiB", "more than 4.0 GiB is refused unread")
    assert peak < 10 * 2**20 and elapsed < 1.0
    assert snapshot(path) == before


def test_a_header_declaring_a_huge_shape_is_refused_unread(tmp_path):
    """A .npy header claims 4e9 float64 (32 GB) over 80 bytes of data: numpy would allocate
    the whole array before finding out; the declared size must match the member's."""
    path = tmp_path / "forged.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("tau.npy", npy_header((4_000_000_000, 16)) + bytes(80))
    before = snapshot(path)
    with pytest.raises(ValueError) as error:
        load_native_log(path)
    assert_one_line(str(error.value), f"{path}: key 'tau' declares shape (4000000000, 16) of "
                    "float64 (512,000,000,000 bytes) but its member holds 80 bytes of data",
                    "refused unread")
    assert snapshot(path) == before


def test_a_real_deflate_bomb_is_refused_by_its_ratio_in_constant_memory(tmp_path):
    """300 MiB of zeros deflate to 300 KiB (1000:1): under the 4 GiB total, but above
    256 MiB, more than 20:1 is a bomb. Refused before the 300 MiB are inflated."""
    path = tmp_path / "zeros.npz"
    count = 300 * 2**20 // 8
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as archive, \
            archive.open("t.npy", "w", force_zip64=True) as member:
        member.write(npy_header((count,)))
        chunk = bytes(2**20)
        for _ in range(300):
            member.write(chunk)
    assert path.stat().st_size < 400 * 2**10
    tracemalloc.start()
    with pytest.raises(ValueError) as error:
        load_native_log(path)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert_one_line(str(error.value), f"{path}: the archive", "key 't': 300.0 MiB",
                    "compression ratio of", "more than 20:1 is refused unread as a zip bomb")
    assert peak < 10 * 2**20


def test_a_small_archive_of_constant_data_compresses_beyond_the_ratio_and_loads(tmp_path):
    """Below 256 MiB any ratio is accepted: 16 MiB of zeros (a still hand without noise,
    all-False contact flags) compress far beyond 20:1 and are no bomb."""
    path = tmp_path / "still.npz"
    np.savez_compressed(path, t=np.arange(10.0), tau=np.zeros((2**17, 16)))
    with zipfile.ZipFile(path) as archive:
        declared = sum(member.file_size for member in archive.infolist())
    assert declared > npz_archive.MAX_COMPRESSION_RATIO * path.stat().st_size
    with npz_archive.open_npz(path, "test archive") as archive:
        assert npz_archive.read_float_array(archive, "tau", str(path)).shape == (2**17, 16)


@pytest.mark.parametrize("member, content, message", [
    ("notes.txt", b"hello", "member 'notes.txt' is not an .npy array"),
    ("q.npy", b"\x93NUMPY\x09\x00rest", "key 'q' has no valid .npy header"),
])
def test_members_that_are_not_npy_arrays_are_named(tmp_path, member, content, message):
    path = tmp_path / "odd.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("t.npy", npy_bytes(np.zeros(3)))
        archive.writestr(member, content)
    with pytest.raises(ValueError) as error:
        load_native_log(path)
    assert_one_line(str(error.value), f"{path}: ", message)


def test_a_key_twice_in_the_archive_is_refused(tmp_path):
    path = tmp_path / "twice.npz"
    with zipfile.ZipFile(path, "w") as archive, pytest.warns(UserWarning, match="Duplicate"):
        archive.writestr("t.npy", npy_bytes(np.zeros(3)))
        archive.writestr("t.npy", npy_bytes(np.ones(3)))
    with pytest.raises(ValueError) as error:
        load_native_log(path)
    assert_one_line(str(error.value), f"{path}: key 't' appears 2 times in the archive")


def test_replay_of_a_bomb_exits_2_with_one_line(tmp_path, capsys):
    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("q.npy", npy_bytes(np.zeros(10)))
        archive.filelist[-1].file_size = 32 * 2**30
    before = snapshot(path)
    assert main(["replay", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert_one_line(err, "drake-inhand replay: error: ", str(path), "key 'q'",
                    "refused unread")
    assert snapshot(path) == before


# --- NaN samples at the estimator's ticks ----------------------------------------------------


def ticks_of(log_t):
    """The sample indices of a 1 kHz log from 0 that the 50 ms ticks land on."""
    return np.flatnonzero(np.isclose(np.mod(log_t + 1e-9, PERIOD), 0.0, atol=1e-6))


def test_torque_nan_at_every_tick_takes_the_newest_good_sample(scenario, sample_log, tmp_path):
    """τ NaN in every 10th sample (10, 20, …): every 50 ms tick lands on one. Each takes
    the sample 1 ms before it; before the fix there was no estimate and an IndexError."""
    tau = sample_log.tau.copy()
    bad = np.arange(10, sample_log.num_samples, 10)
    tau[bad] = np.nan
    path = tmp_path / "nan_ticks.npz"
    save_native_log(path, dc.replace(sample_log, tau=tau))
    before = snapshot(path)
    prepared, out = replay(scenario, open_log(path), period=PERIOD)
    assert any(f"{len(bad)} of 601 samples have NaN or infinite model-joint values (first: "
               "sample 10, in tau); they are dropped: each estimator tick takes the newest "
               "sample before it that has none" in w for w in prepared.warnings)
    used = np.rint(out.log_times * 1000).astype(int)
    ticks = ticks_of(sample_log.t)
    np.testing.assert_array_equal(used, np.r_[0, ticks[1:] - 1])
    assert out.summary()["samples_dropped"] == len(bad)
    assert out.summary()["estimator"]["rejected_samples"] == 0
    assert np.isfinite(out.estimate.X_PO).all()
    assert snapshot(path) == before


def test_torque_nan_at_every_tick_from_the_first_sample_replays(scenario, sample_log):
    """The issue's case: every 10th sample from sample 0 bad. The replay starts at the first
    good sample and estimates at every tick."""
    tau = sample_log.tau.copy()
    tau[::10] = np.nan
    prepared, out = replay(scenario, from_native(dc.replace(sample_log, tau=tau), "nan.npz"))
    # Replay time 0 is sample 1; its ticks land on samples 1, 51, …, 551, and the last
    # good sample, 599, ends it.
    used = np.rint(out.log_times * 1000).astype(int)
    np.testing.assert_array_equal(used, np.r_[np.arange(1, 600, 50), 599])


def test_a_bag_whose_effort_is_empty_in_every_10th_message_replays(scenario, sample_log,
                                                                    tmp_path):
    log = sample_log
    messages = joint_state_messages(log.t, log.joint_names, log.q, log.v, log.tau)
    for k in range(0, len(messages), 10):
        messages[k]["effort"] = np.zeros(0)
    bag = write_ros1_bag(tmp_path / "effort.bag", messages)
    before = snapshot(bag)
    imported = load_joint_state_bag(bag)
    assert any("61 of 601 messages have an empty effort array; the replay drops their "
               "samples" in w for w in imported.warnings)
    assert np.isnan(imported.tau[::10]).all() and np.isfinite(imported.tau[1::10]).all()
    _, out = replay(scenario, imported)
    used = np.rint(out.log_times * 1000).astype(int)
    np.testing.assert_array_equal(used, np.r_[np.arange(1, 600, 50), 599])
    assert snapshot(bag) == before


def test_a_log_without_any_good_sample_is_one_clean_error(sample_log):
    tau = sample_log.tau.copy()
    tau[:, 3] = np.nan
    with pytest.raises(ValueError) as error:
        prepare_log(from_native(dc.replace(sample_log, tau=tau), "bad.npz"),
                    sample_log.joint_names)
    assert_one_line(str(error.value), "bad.npz: no sample has finite values for every model "
                    "joint: 601 of 601 samples have NaN or infinite model-joint values (first: "
                    "sample 0, in tau)")


def test_no_tick_with_a_usable_sample_is_a_clean_error_not_an_index_error(scenario, sample_log):
    """A log the estimator rejects at every tick (here NaN, handed over without prepare_log's
    dropping; in practice implausible readings) leaves no estimate: run_replay says so."""
    log = from_native(sample_log, "rejected.npz")
    log = dc.replace(log, tau=np.full_like(log.tau, np.nan))
    prepared = PreparedLog(log, True, [])
    with pytest.raises(ValueError) as error:
        run_replay(SCENARIO, copy.deepcopy(scenario), prepared, progress=False)
    assert not isinstance(error.value, IndexError)
    assert_one_line(str(error.value), "rejected.npz: the estimator took no step: no tick of "
                    "its period had a usable sample (13 rejected", "over its 601 samples")


# --- Gaps ------------------------------------------------------------------------------------


def two_segments(log, gap_s):
    """The log's first and last 0.3 s, ``gap_s`` apart."""
    t = log.t.copy()
    t[300:] += gap_s
    return dc.replace(log, t=t)


def test_a_gap_of_1e9_s_replays_in_seconds_with_a_warning(scenario, sample_log, tmp_path,
                                                          capsys):
    path = tmp_path / "gap.npz"
    save_native_log(path, two_segments(sample_log, 1e9))
    before = snapshot(path)
    prepared = prepare_log(open_log(path), sample_log.joint_names, period=PERIOD)
    limit = longest_replayed_gap(PERIOD)
    assert limit == 1.0
    gap_warnings = [w for w in prepared.warnings if "gap" in w]
    assert len(gap_warnings) == 1
    assert_one_line(gap_warnings[0], f"{path}: a gap of 1e+09 s after sample 299 (t = "
                    "0.299000 s on the log's clock) is longer than the replay's limit of 1 s "
                    "(max(1 s, 20 estimator periods of 0.05 s)); the replay skips it to 1 s")
    started = time.perf_counter()
    out = run_replay(SCENARIO, copy.deepcopy(scenario), prepared, progress=False)
    assert time.perf_counter() - started < 30.0
    # Bounded: the replay covers 0.6 s of samples and 1 s of gap, not 1e9 s.
    assert out.replayed_s == pytest.approx(0.6 + limit - 0.001, abs=1e-6)
    assert len(out.estimate.t) <= int(out.replayed_s / PERIOD) + 2
    # The estimates' stamps on the log's clock, across the skipped gap.
    log_times = out.log_times
    after = log_times > 1e8
    assert after.any() and (~after).any()
    # Ticks up to 0.3 s, the last of them taking sample 299 (0.299 s).
    np.testing.assert_allclose(log_times[~after], np.r_[np.arange(0, 0.3, PERIOD), 0.299],
                               atol=1e-9)
    # After it, the tick at 1.3 s of replay takes sample 300 or 301 (1e9 + 0.3 s resolves
    # only to 1.2e-7 s, the stamps' tolerance), and each estimate is at a sample's stamp.
    assert 1e9 + 0.3 - 1e-6 <= log_times[after][0] <= 1e9 + 0.301 + 1e-6
    assert log_times[after][-1] == pytest.approx(1e9 + 0.6, abs=1e-6)
    stamps = open_log(path).t
    assert np.abs(log_times[:, None] - stamps[None, :]).min(axis=1).max() < 1e-6
    summary = out.summary()
    assert summary["gaps_skipped_s"] == pytest.approx(1e9 - limit + 0.001, abs=1e-6)
    assert summary["time_span_s"] == pytest.approx([0.0, 1e9 + 0.6])
    tum = write_tum(tmp_path / "gap.tum", log_times, out.estimate.X_PO)
    np.testing.assert_allclose(np.loadtxt(tum)[:, 0], log_times, atol=1e-6)
    assert snapshot(path) == before


def test_the_replay_command_skips_a_gap(sample_log, tmp_path, capsys):
    """Through the command line: the TUM file has the log's stamps, the summary the gap."""
    path = tmp_path / "gap.npz"
    save_native_log(path, two_segments(sample_log, 1e9))
    tum, summary = tmp_path / "gap.tum", tmp_path / "gap.json"
    started = time.perf_counter()
    code = main(["replay", str(path), "--quiet", "--tum", str(tum), "--summary", str(summary)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert time.perf_counter() - started < 60.0 and "Traceback" not in captured.err
    stamps = np.loadtxt(tum)[:, 0]
    assert stamps[0] == pytest.approx(0.0) and stamps[-1] == pytest.approx(1e9 + 0.6, abs=1e-6)
    data = json.loads(summary.read_text())
    assert any("a gap of 1e+09 s after sample 299" in w for w in data["warnings"])


def test_a_year_between_two_bag_messages_replays_at_its_usual_rate(scenario, sample_log,
                                                                   tmp_path):
    year_ns = 365 * 24 * 3600 * 10**9
    log = sample_log
    messages = joint_state_messages(log.t, log.joint_names, log.q, log.v, log.tau,
                                    start_ns=1_700_000_000 * 10**9)
    for message in messages[300:]:
        message["stamp"] += year_ns
    bag = write_ros1_bag(tmp_path / "year.bag", messages)
    prepared = prepare_log(load_joint_state_bag(bag), log.joint_names, period=PERIOD)
    assert any("a gap of 3.1536e+07 s after sample 299" in w for w in prepared.warnings)
    out = run_replay(SCENARIO, copy.deepcopy(scenario), prepared, progress=False)
    assert out.replayed_s < 2.0
    assert out.log_times[-1] == pytest.approx(1.7e9 + year_ns / 1e9 + 0.6, abs=1e-5)


def test_a_log_without_gaps_replays_bit_for_bit_as_before(scenario, sample_log):
    """Without a long gap the timeline is the log's own stamps: nothing is shifted."""
    prepared = prepare_log(from_native(sample_log, "sample"), sample_log.joint_names,
                           period=PERIOD)
    assert prepared.warnings == [] and prepared.timeline.t is prepared.log.t
    assert not prepared.timeline.skipped.any()


# --- Sample rates ----------------------------------------------------------------------------


def test_stamps_in_milliseconds_warn_about_the_rate(sample_log):
    """1 kHz stamped in ms reads as 1 Hz: 20 times sparser than the 50 ms period."""
    in_ms = from_native(dc.replace(sample_log, t=sample_log.t * 1000.0), "ms.npz")
    prepared = prepare_log(in_ms, sample_log.joint_names, period=PERIOD)
    rate = [w for w in prepared.warnings if "sparser" in w]
    assert len(rate) == 1
    assert_one_line(rate[0], "ms.npz: the samples are 1 Hz (median interval 1 s), sparser "
                    "than the estimator's period of 0.05 s",
                    "if the stamps are in milliseconds, the log is 1000 Hz: convert them to "
                    "seconds")


def test_a_rate_just_sparser_than_the_period_warns_without_the_ms_hint(sample_log):
    sparse = from_native(sample_log, "sparse").rows(np.arange(601) % 100 == 0)
    prepared = prepare_log(sparse, sample_log.joint_names, period=PERIOD)
    (rate,) = [w for w in prepared.warnings if "sparser" in w]
    assert "10 Hz" in rate and "milliseconds" not in rate


def test_very_irregular_stamps_warn(sample_log):
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.exponential(0.002, sample_log.num_samples))
    irregular = from_native(dc.replace(sample_log, t=t), "poisson.npz")
    prepared = prepare_log(irregular, sample_log.joint_names, period=PERIOD)
    (warning,) = [w for w in prepared.warnings if "irregular" in w]
    assert_one_line(warning, "poisson.npz: the stamps are very irregular",
                    "more than 0.5 × the median")


def test_a_timeline_for_another_period_is_remade_by_run_replay(scenario, sample_log):
    """prepare_log without a period leaves the timeline to run_replay, which makes it at the
    setup's period; its warnings reach the summary."""
    first = from_native(sample_log, "ms.npz").rows(np.arange(601) < 41)
    in_ms = dc.replace(first, t=first.t * 1000.0)
    prepared = prepare_log(in_ms, sample_log.joint_names)
    assert prepared.timeline is None and not any("sparser" in w for w in prepared.warnings)
    out = run_replay(SCENARIO, copy.deepcopy(scenario), prepared, progress=False)
    assert out.prepared.timeline.period == PERIOD
    assert sum("sparser" in w for w in out.summary()["warnings"]) == 1


# --- The log's scenario ----------------------------------------------------------------------


def test_a_log_naming_a_scenario_file_is_refused(sample_log, tmp_path):
    """A log's scenario string is data: replay loads only a built-in scenario by it."""
    target = tmp_path / "evil.yaml"
    target.write_text("description: not to be loaded\n")
    before = snapshot(target)
    log = from_native(dc.replace(sample_log, scenario=str(target)), "evil_log.npz")
    with pytest.raises(ValueError) as error:
        replay_scenario_name(log, None)
    assert_one_line(str(error.value), f"evil_log.npz: the log names scenario '{target}', which "
                    "is not a built-in scenario (fingertip_grasp,",
                    "pass --scenario NAME_OR_FILE or --setup FILE explicitly")
    assert snapshot(target) == before
    # Given explicitly, the user's choice stands (with a warning that the names differ).
    name, _ = replay_scenario_name(log, "power_grasp")
    assert name == "power_grasp"


def test_a_huge_or_multiline_scenario_string_gives_a_short_line(sample_log):
    log = from_native(dc.replace(sample_log, scenario="x\n" * 10**6), "long.npz")
    with pytest.raises(ValueError) as error:
        replay_scenario_name(log, None)
    assert_one_line(str(error.value), "long.npz: the log names scenario 'x\\nx\\n")
    assert len(str(error.value)) < 400


def test_a_built_in_scenario_named_by_the_log_is_used_without_warning(sample_log):
    log = from_native(sample_log, "sample.npz")
    name, named = replay_scenario_name(log, None)
    assert name == "power_grasp" and named.warnings == []
    name, same = replay_scenario_name(log, "power_grasp")
    assert name == "power_grasp" and same.warnings == []


def test_another_scenario_than_the_log_names_is_a_warning(sample_log):
    log = from_native(dc.replace(sample_log, scenario="fingertip_grasp"), "fingertip.npz")
    name, checked = replay_scenario_name(log, "power_grasp")
    assert name == "power_grasp" and log.warnings == []
    (warning,) = checked.warnings
    assert_one_line(warning, "fingertip.npz: the log was recorded with scenario "
                    "'fingertip_grasp'; replaying it with 'power_grasp' (--scenario)")
    prepared = prepare_log(checked, sample_log.joint_names, period=PERIOD)
    assert warning in prepared.warnings
    _, by_file = replay_scenario_name(log, str(resources.SAMPLE_LOG.parent / "x.yaml"))
    assert "replaying it with" in by_file.warnings[0]
    _, unnamed = replay_scenario_name(dc.replace(log, scenario=""), "power_grasp")
    assert unnamed.warnings == []


@pytest.mark.parametrize("missing", ["X_PO_init", "in_contact", "both"])
def test_a_log_with_truth_but_no_initial_estimate_or_true_contacts_replays(tmp_path, capsys,
                                                                         missing):
    """The summary scores what the log's truth allows; the printout names only that."""
    import dataclasses

    from drake_inhand import cli
    from drake_inhand.logs.native import load_native_log, save_native_log
    from drake_inhand.model.resources import SAMPLE_LOG

    log = load_native_log(SAMPLE_LOG)
    cut = {"X_PO_init": None} if missing != "in_contact" else {}
    if missing != "X_PO_init":
        cut |= {"in_contact": None, "contact_link_names": []}
    path = tmp_path / "partial_truth.npz"
    save_native_log(path, dataclasses.replace(log, **cut))
    assert cli.main(["replay", str(path), "--scenario", "power_grasp", "--quiet"]) == 0
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    assert "final error" in captured.out
    assert ("no tracking" in captured.out) == (missing == "in_contact")
    assert ("F1" in captured.out) == (missing == "X_PO_init")
