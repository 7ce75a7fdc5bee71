"""Multi-seed evaluation: each scenario over seeds, the estimator in the loop, medians.

Each seed draws its own sensor noise and its own "vision" error (from the scenario's stated
σ; none with ``--exact-start``), so the table shows what a user should expect, not one lucky
run.

    drake-inhand evaluate --seeds 0-9 --json out/evaluate.json
"""

from __future__ import annotations

import argparse
import copy
import dataclasses as dc
import json
import multiprocessing
import os
from pathlib import Path

import numpy as np
from tqdm import tqdm

from drake_inhand.estimation.estimator_config import parse_override
from drake_inhand.evaluation.bench_cases import calibration_scales
from drake_inhand.logs.atomic_files import write_text_atomically
from drake_inhand.logs.native import save_native_log
from drake_inhand.sim.scenario import (
    CONTACT_MODELS,
    load_scenario,
    scenario_names,
    validate_scenario,
)
from drake_inhand.sim.simulate import run_simulation

# The paper's results (Pfanne & Chalon, Exp. 1-3): final error in mm and degrees.
PAPER = {
    "power_grasp": {"no_tracking": (22.0, 7.0), "ekf": (3.0, 4.0)},
    "fingertip_grasp": {"no_tracking": (20.0, 8.0), "ekf": (7.0, 6.0)},
    "inhand_rotation": {"no_tracking": (None, None), "ekf": (2.0, 2.0)},
}


# The per-axis errors and σ's (metrics.object_frame_errors) the axes table shows.
AXIS_KEYS = ("final_rotation_error_O_deg", "final_rotation_sigma_O_deg",
             "vision_rotation_error_O_deg", "no_tracking_rotation_error_O_deg",
             "final_position_error_O_mm", "final_position_sigma_O_mm",
             "vision_position_error_O_mm", "no_tracking_position_error_O_mm")


def parse_seeds(text: str, flag: str = "--seeds") -> list[int]:
    """'0-9' or '0,3,5' or '4' -> list of seeds; errors name ``flag``."""
    expected = f"{flag}: expected non-negative seeds like 0-9 or 1,4, got '{text}'"
    seeds = []
    try:
        for part in text.split(","):
            if "-" in part:
                low, high = part.split("-")
                seeds += list(range(int(low), int(high) + 1))
            else:
                seeds.append(int(part))
    except ValueError as error:
        raise ValueError(expected) from error
    if not seeds or min(seeds) < 0:
        raise ValueError(expected)
    return seeds


@dc.dataclass(frozen=True)
class RunJob:
    """One simulated run of a multi-seed evaluation or of the bench."""

    scenario: str
    seed: int
    period: float | None = None  # estimator period (s); None: the scenario's
    log_dir: str | None = None  # also save the native log there
    faults: dict = dc.field(default_factory=dict)  # SensorFaults fields to set
    # EstimatorConfig fields multiplied by a factor (the bench's calibration).
    estimator_scales: dict = dc.field(default_factory=dict)
    duration: float | None = None  # None: the scenario's
    label: str = ""  # the bench's case name
    # Start the estimate at the true initial pose (P₀ as stated): the error that does not
    # come from the vision estimate.
    exact_start: bool = False
    # The simulator's contact model in place of the scenario's ("" keeps it).
    contact_model: str = ""
    # EstimatorConfig fields set to these values (evaluate --estimator FIELD=VALUE).
    estimator_overrides: dict = dc.field(default_factory=dict)


def job_scenario(job: RunJob, where: str = ""):
    """The job's scenario with its settings applied, validated (errors name ``where``, by
    default the scenario and the job's label)."""
    _, scenario = load_scenario(job.scenario)
    scenario = copy.deepcopy(scenario)
    scenario.vision.sample_from_seed = not job.exact_start
    if job.exact_start:
        scenario.vision.translation_error = [0.0, 0.0, 0.0]
        scenario.vision.rotation_error_deg = [0.0, 0.0, 0.0]
    if job.period is not None:
        scenario.estimator.period = job.period
    if job.contact_model:
        scenario.plant_config.contact_model = job.contact_model
    for field, value in job.faults.items():
        setattr(scenario.sensor.faults, field, value)
    for field, factor in job.estimator_scales.items():
        setattr(scenario.estimator, field, getattr(scenario.estimator, field) * factor)
    for field, value in job.estimator_overrides.items():
        setattr(scenario.estimator, field, value)
    validate_scenario(scenario, where or f"{job.scenario} ({job.label or 'evaluate'})")
    return scenario


def estimator_overrides(texts: list[str], names, program: str) -> dict:
    """The EstimatorConfig fields of ``--estimator FIELD=VALUE``, each checked in every
    scenario of ``names`` before any run starts (a ValueError names the scenario)."""
    overrides = dict(parse_override(text) for text in texts)
    if "enabled" in overrides:
        raise ValueError(f"--estimator enabled: {program} always runs the estimator")
    for name in names:
        job_scenario(RunJob(name, 0, estimator_overrides=overrides),
                     f"{name} with --estimator {' '.join(texts)}")
    return overrides


def run_one(job: RunJob) -> dict:
    """Simulates one job with the estimator; returns its summary."""
    scenario = job_scenario(job)
    result = run_simulation(job.scenario, scenario, seed=job.seed, duration=job.duration,
                            progress=False)
    if job.log_dir is not None:
        save_native_log(Path(job.log_dir) / f"{job.scenario}_seed{job.seed}.npz", result.log)
    return result.summary() | {"case": job.label, "exact_start": job.exact_start,
                               "contact_model": scenario.plant_config.contact_model,
                               "estimator_overrides": dict(job.estimator_overrides),
                               "estimator_scales": dict(job.estimator_scales)}


def simulated_with(contact_model: str) -> str:
    """', simulated with X contact' for a replaced contact model ('' keeps the scenario's)."""
    return f", simulated with {contact_model} contact" if contact_model else ""


def estimator_settings(overrides: dict, k: float | None) -> str:
    """', estimator F = V, model σ and Q at k = K' for the settings that replaced the
    defaults ('' for none)."""
    return ("".join(f", estimator {field} = {value}" for field, value in overrides.items())
            + ("" if k is None else f", model σ and Q at k = {k:g}"))


def run_all(jobs: list, *, processes=None, progress=True, desc="evaluate", work=None) -> list:
    """``work`` (default run_one; a module-level function of a job) over ``jobs`` in forked
    processes (each builds its own diagrams; nothing Drake is shared), in job order."""
    processes = max(1, min(processes or os.cpu_count() or 1, len(jobs)))
    with multiprocessing.get_context("fork").Pool(processes) as pool:
        results = pool.imap(work or run_one, jobs)
        if progress:
            results = tqdm(results, total=len(jobs), desc=desc, unit="run")
        return list(results)


def evaluate(names, seeds, *, period=None, jobs=None, log_dir=None, progress=True,
             exact_start=False, contact_model="", estimator_overrides=None, k=None) -> list:
    """Every scenario of ``names`` over ``seeds``; ``k``: the calibration's knob in place of
    CALIBRATED_K (``bench_cases.calibration_scales``)."""
    if log_dir is not None:
        Path(log_dir).mkdir(parents=True, exist_ok=True)
    scales = {} if k is None else calibration_scales(k)
    work = [RunJob(name, seed, period, None if log_dir is None else str(log_dir),
                   exact_start=exact_start, contact_model=contact_model,
                   estimator_overrides=dict(estimator_overrides or {}),
                   estimator_scales=scales)
            for name in names for seed in seeds]
    return run_all(work, processes=jobs, progress=progress)


def estimator_runs(summaries: list) -> dict:
    """Scenario -> the ``estimator`` summaries of its runs, in the order they came."""
    runs = {}
    for summary in summaries:
        runs.setdefault(summary["scenario"], []).append(summary["estimator"])
    return runs


def median_table(summaries: list) -> dict:
    """Per scenario: medians over seeds of the final errors, EKF and no tracking."""
    table = {}
    for name, runs in estimator_runs(summaries).items():
        def median(key, runs=runs):
            return float(np.median([r[key] for r in runs]))

        table[name] = {
            "seeds": [s["seed"] for s in summaries if s["scenario"] == name],
            "no_tracking_mm": median("no_tracking_position_error_mm"),
            "no_tracking_deg": median("no_tracking_orientation_error_deg"),
            "ekf_mm": median("final_position_error_mm"),
            "ekf_deg": median("final_orientation_error_deg"),
            "ekf_rms_mm": median("rms_position_error_mm"),
            "contact_f1": median("contact_f1"),
            "nees_mean": median("nees_mean"),
            "step_time_ms_median": median("step_time_ms_median"),
            "orientation": "tilt" if "final_tilt_error_deg" in runs[0] else "full",
        }
        if all(AXIS_KEYS[0] in r for r in runs):
            # Per axis of O, the median size of the error (and of the filter's 1σ).
            table[name]["axes"] = {key: np.median(np.abs([r[key] for r in runs]), axis=0).tolist()
                                   for key in AXIS_KEYS}
    return table


def format_axes_table(table: dict) -> str:
    """Where the final error lies: per axis of the object frame O, EKF |error| (its 1σ), the
    initial estimate's |error| and no tracking's, medians over seeds."""
    def with_sigmas(errors, sigmas, unit):
        pairs = zip(errors, sigmas, strict=True)
        return ", ".join(f"{e:.1f} ({s:.1f})" for e, s in pairs) + f" {unit}"

    def plain(errors, unit):
        return ", ".join(f"{e:.1f}" for e in errors) + f" {unit}"

    lines = ["| scenario | about x_O, y_O, z_O: EKF (1σ) | vision | no tracking "
             "| along x_O, y_O, z_O: EKF (1σ) | vision | no tracking |",
             "|---|---|---|---|---|---|---|"]
    for name, row in table.items():
        if "axes" not in row:
            continue
        a = row["axes"]
        cells = [with_sigmas(a["final_rotation_error_O_deg"], a["final_rotation_sigma_O_deg"], "°"),
                 plain(a["vision_rotation_error_O_deg"], "°"),
                 plain(a["no_tracking_rotation_error_O_deg"], "°"),
                 with_sigmas(a["final_position_error_O_mm"], a["final_position_sigma_O_mm"], "mm"),
                 plain(a["vision_position_error_O_mm"], "mm"),
                 plain(a["no_tracking_position_error_O_mm"], "mm")]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


# A link counts as held without a true contact in a run above this share of its steps (a
# step or two around a true touch is timing, not a false contact).
FALSE_CONTACT_SHARE = 0.02


def format_false_contacts(summaries: list) -> str:
    """Per scenario, the links held while the simulator has them not touching
    (``false_contacts`` of each run): in how many runs, and the range of the share of the
    run's steps, for the runs above FALSE_CONTACT_SHARE."""
    lines = ["| scenario | links held without a true contact: runs (share of the steps) |",
             "|---|---|"]
    for name, runs in estimator_runs(summaries).items():
        if not all("false_contacts" in r for r in runs):
            continue
        shares = {}
        for run in runs:
            for link, share in run["false_contacts"].items():
                if share > FALSE_CONTACT_SHARE:
                    shares.setdefault(link, []).append(share)
        cells = [f"{link} {len(v)}/{len(runs)} ({100 * min(v):.0f}–{100 * max(v):.0f} %)"
                 for link, v in sorted(shares.items(), key=lambda item: -len(item[1]))]
        lines.append(f"| {name} | {', '.join(cells) or 'none'} |")
    return "\n".join(lines)


def format_table(table: dict) -> str:
    def pair(mm, deg):
        return "—" if mm is None else f"{mm:.1f} mm, {deg:.1f}°"

    lines = ["| scenario | no tracking | EKF | paper (no tracking → EKF) | contact F1 | NEES |",
             "|---|---|---|---|---|---|"]
    for name, row in table.items():
        paper = PAPER.get(name, {"no_tracking": (None, None), "ekf": (None, None)})
        lines.append(
            f"| {name} | {pair(row['no_tracking_mm'], row['no_tracking_deg'])} "
            f"| {pair(row['ekf_mm'], row['ekf_deg'])} "
            f"| {pair(*paper['no_tracking'])} → {pair(*paper['ekf'])} "
            f"| {row['contact_f1']:.2f} | {row['nees_mean']:.1f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="drake-inhand evaluate",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="*", default=None, help="default: all")
    parser.add_argument("--seeds", default="0-9")
    parser.add_argument("--period", type=float, default=None, help="estimator period (s)")
    parser.add_argument("--jobs", type=int, default=None, help="processes (default: cores)")
    parser.add_argument("--log-dir", type=Path, default=None, help="also save native logs")
    parser.add_argument("--json", type=Path, default=None, help="write summaries and medians")
    parser.add_argument("--exact-start", action="store_true",
                        help="start the estimate at the true pose (no vision error, P₀ as "
                             "stated): the error that does not come from the vision estimate")
    parser.add_argument("--contact-model", choices=CONTACT_MODELS, default="",
                        help="the simulator's contact model in place of each scenario's")
    parser.add_argument("--estimator", action="append", default=[], metavar="FIELD=VALUE",
                        help="set an estimator setting (SI) in every scenario, e.g. "
                             "q_contact_position=0; repeatable")
    parser.add_argument("--k", type=float, default=None,
                        help="every model σ at K times its first estimate and Q at K² (the "
                             "calibration's knob), in place of CALIBRATED_K")
    args = parser.parse_args(argv)
    names = args.scenarios or scenario_names()
    try:
        overrides = estimator_overrides(args.estimator, names, "evaluate")
        if args.k is not None:
            calibration_scales(args.k)
        seeds = parse_seeds(args.seeds)
    except ValueError as error:
        parser.error(str(error))
    summaries = evaluate(names, seeds, period=args.period, jobs=args.jobs,
                         log_dir=args.log_dir, exact_start=args.exact_start,
                         contact_model=args.contact_model, estimator_overrides=overrides,
                         k=args.k)
    table = median_table(summaries)
    start = ("from the true initial pose (no vision error), so no tracking is how far the "
             "object moves" if args.exact_start else "from a seeded vision error")
    print(f"Medians over seeds {args.seeds}, {start}{simulated_with(args.contact_model)}"
          f"{estimator_settings(overrides, args.k)}; orientation of symmetric objects is the "
          "tilt.")
    print(format_table(table))
    print("\nWhere the final error lies, per axis of the object frame O (medians of |error| and"
          " of the filter's 1σ; vision: the initial estimate's error; about a symmetry axis, the"
          " spin, which is not estimated):")
    print(format_axes_table(table))
    print(f"\nContacts held where the simulator has none, in more than "
          f"{100 * FALSE_CONTACT_SHARE:.0f} % of a run's steps:")
    print(format_false_contacts(summaries))
    if args.json:
        write_medians_and_runs(args.json, table, summaries)
    return 0


def write_medians_and_runs(path: Path, medians: dict, runs: list) -> None:
    """The JSON of a multi-seed command: its medians and every run, at ``path``."""
    write_text_atomically(path, json.dumps({"medians": medians, "runs": runs}, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    raise SystemExit(main())
