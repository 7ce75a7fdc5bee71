"""drake-inhand bench: accuracy, consistency, contacts, speed and sensor faults, over seeds.

    drake-inhand bench --out out/bench --results docs/results.md --readme README.md

runs every scenario over the clean seeds and each sensor fault of ``bench_cases`` over the
fault seeds, in parallel over the machine's cores, then the speed runs one at a time (so
that they do not share a core). It writes ``bench.json`` (every run's summary and the
aggregates) and ``bench.md`` (the tables) into ``--out``; ``--results`` writes the tables,
each with the command that produces it, into ``docs/results.md`` (keeping the notes after
its end marker), and ``--readme`` puts the headline table between the README's bench markers
and changes nothing else there. ``--from-json FILE`` renders the tables of a finished bench
again, without running anything. ``--calibrate`` runs the calibration of Q and R instead,
``--long-run`` the long run. ``--estimator FIELD=VALUE`` and ``--k`` run another setting of
the estimator (a detection torque, a calibration knob) through the same bench, never into
the docs.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from drake_inhand.estimation.estimator_config import CALIBRATED_K
from drake_inhand.evaluation import bench_cases as cases
from drake_inhand.evaluation import bench_report as report
from drake_inhand.evaluation.benchmarks.realtime import machine_info
from drake_inhand.evaluation.evaluate import (
    RunJob,
    estimator_overrides,
    parse_seeds,
    run_all,
)
from drake_inhand.evaluation.long_run import format_long_run, long_run_verdict, run_long
from drake_inhand.logs.atomic_files import write_text_atomically
from drake_inhand.sim.scenario import CONTACT_MODELS, scenario_names

# Keys that measure the machine, not the estimator: left out of the determinism check.
TIMING_KEYS = ("step_time", "realtime_factor", "wall_time")


def bench_jobs(names, clean_seeds, fault_seeds, fault_cases, duration=None, **settings
               ) -> list:
    """The clean and fault runs; ``settings`` are RunJob fields that every run takes
    (``contact_model``, ``estimator_overrides``, ``estimator_scales``)."""
    jobs = [RunJob(name, seed, duration=duration, label="clean", **settings)
            for name in names for seed in clean_seeds]
    for case in fault_cases:
        faults = cases.FAULT_CASES[case][1]
        jobs += [RunJob(name, seed, faults=faults, duration=duration, label=case, **settings)
                 for name in names for seed in fault_seeds]
    return jobs


def speed_jobs(names, seeds, periods, duration=None, **settings) -> list:
    return [RunJob(name, seed, period=period, duration=duration, label=f"speed {period}",
                   **settings)
            for name in names for period in periods for seed in seeds]


def _median(runs, key):
    return float(np.median([r["estimator"][key] for r in runs]))


def aggregate(runs: list) -> dict:
    """The numbers of one (scenario, case) over its seeds."""
    est = [r["estimator"] for r in runs]
    final_mm = np.array([e["final_position_error_mm"] for e in est])
    final_deg = np.array([e["final_orientation_error_deg"] for e in est])
    still_mm = np.array([e["no_tracking_position_error_mm"] for e in est])
    still_deg = np.array([e["no_tracking_orientation_error_deg"] for e in est])
    return {
        "seeds": [r["seed"] for r in runs],
        "final_position_error_mm": float(np.median(final_mm)),
        "final_position_error_mm_iqr": [float(v) for v in np.percentile(final_mm, [25, 75])],
        "final_orientation_error_deg": float(np.median(final_deg)),
        "final_orientation_error_deg_iqr": [float(v) for v in np.percentile(final_deg, [25, 75])],
        "rms_position_error_mm": _median(runs, "rms_position_error_mm"),
        "rms_orientation_error_deg": _median(runs, "rms_orientation_error_deg"),
        "no_tracking_position_error_mm": float(np.median(still_mm)),
        "no_tracking_orientation_error_deg": float(np.median(still_deg)),
        "no_tracking_rms_position_error_mm": _median(runs, "no_tracking_rms_position_error_mm"),
        "no_tracking_rms_orientation_error_deg":
            _median(runs, "no_tracking_rms_orientation_error_deg"),
        "nees_mean": _median(runs, "nees_mean"),
        "nees_dof": est[0]["nees_dof"],
        # Every run has one row per step and the runs of a case are equally long: the mean
        # of the runs' fractions is the fraction over all their steps.
        "nees_in_95_fraction": float(np.mean([e["nees_in_95_fraction"] for e in est])),
        "inside_3sigma_fraction": float(np.mean([e["inside_3sigma_fraction"] for e in est])),
        "contact_precision": _median(runs, "contact_precision"),
        "contact_recall": _median(runs, "contact_recall"),
        "contact_f1": _median(runs, "contact_f1"),
        "rejected_samples": int(sum(e["rejected_samples"] for e in est)),
        "rejected_updates": int(sum(e["rejected_updates"] for e in est)),
        "replaced_readings": int(sum(e["replaced_readings"] for e in est)),
        "non_finite_runs": int(sum(not e["estimate_finite"] for e in est)),
        "position_beyond_no_tracking_runs": int(np.sum(final_mm > still_mm)),
        "orientation_beyond_no_tracking_runs": int(np.sum(final_deg > still_deg)),
    }


def paired_cost(case_runs: list, clean_runs: list) -> dict:
    """Median over the seeds both have of (fault − clean) final errors."""
    clean = {r["seed"]: r["estimator"] for r in clean_runs}
    pairs = [(r["estimator"], clean[r["seed"]]) for r in case_runs if r["seed"] in clean]
    if not pairs:
        return {}

    def diverged(a, b, error, still, sigma):
        # Further off than both no tracking and the clean run by more than its own 3σ.
        return a[error] > max(a[still], b[error]) + 3.0 * a[sigma]

    return {
        "cost_position_mm": float(np.median([a["final_position_error_mm"]
                                             - b["final_position_error_mm"] for a, b in pairs])),
        "cost_orientation_deg": float(np.median(
            [a["final_orientation_error_deg"] - b["final_orientation_error_deg"]
             for a, b in pairs])),
        "position_diverged_runs": int(sum(diverged(
            a, b, "final_position_error_mm", "no_tracking_position_error_mm",
            "final_position_sigma_mm") for a, b in pairs)),
        "orientation_diverged_runs": int(sum(diverged(
            a, b, "final_orientation_error_deg", "no_tracking_orientation_error_deg",
            "final_orientation_sigma_deg") for a, b in pairs)),
    }


def summarise(runs: list, speed: list) -> dict:
    results = {}
    for name in dict.fromkeys(r["scenario"] for r in runs):
        mine = [r for r in runs if r["scenario"] == name]
        clean = [r for r in mine if r["case"] == "clean"]
        results[name] = {}
        for case in dict.fromkeys(r["case"] for r in mine):
            case_runs = [r for r in mine if r["case"] == case]
            row = aggregate(case_runs)
            if case != "clean":
                row |= paired_cost(case_runs, clean)
            results[name][case] = row
    fault_seeds = {r["seed"] for r in runs if r["case"] != "clean"}
    clean_on_fault_seeds = {
        name: aggregate([r for r in runs if r["scenario"] == name and r["case"] == "clean"
                         and r["seed"] in fault_seeds])
        for name in results if fault_seeds}
    timing = {}
    for r in speed:
        key = f"{r['scenario']}@{r['estimator_period_s']}"
        timing.setdefault(key, []).append(r)
    speed_rows = {key: {
        "scenario": rs[0]["scenario"],
        "period_s": rs[0]["estimator_period_s"],
        "step_time_ms_median": _median(rs, "step_time_ms_median"),
        "step_time_ms_p95": _median(rs, "step_time_ms_p95"),
        "contacts_median": _median(rs, "contacts_median"),
        "realtime_factor": float(np.median([r["realtime_factor"] for r in rs])),
    } for key, rs in timing.items()}
    return {"results": results, "clean_on_fault_seeds": clean_on_fault_seeds,
            "speed": speed_rows}


def strip_timings(value):
    """``value`` without the keys that measure the machine (for the determinism check)."""
    if isinstance(value, dict):
        return {k: strip_timings(v) for k, v in value.items()
                if not any(t in k for t in TIMING_KEYS)}
    if isinstance(value, list):
        return [strip_timings(v) for v in value]
    return value


def machine() -> str:
    info = machine_info()
    return f"{info['cpu_count']} cores, {info['processor'] or info['machine']}"


def run_bench(names, clean_seeds, fault_seeds, fault_cases, speed_seeds, periods, *,
              processes=None, duration=None, progress=True, contact_model="",
              estimator_overrides=None, k=None) -> dict:
    """``estimator_overrides``: EstimatorConfig fields set in every run; ``k``: the
    calibration's knob in place of CALIBRATED_K."""
    start = time.perf_counter()
    settings = dict(contact_model=contact_model,
                    estimator_overrides=dict(estimator_overrides or {}),
                    estimator_scales={} if k is None else cases.calibration_scales(k))
    runs = run_all(bench_jobs(names, clean_seeds, fault_seeds, fault_cases, duration,
                              **settings),
                   processes=processes, progress=progress, desc="bench")
    speed = run_all(speed_jobs(names, speed_seeds, periods, duration, **settings),
                    processes=1, progress=progress,
                    desc="speed") if speed_seeds and periods else []
    bench = {
        "config": {"scenarios": list(names), "clean_seeds": _seed_text(clean_seeds),
                   "fault_seeds": _seed_text(fault_seeds), "fault_cases": list(fault_cases),
                   "speed_seeds": _seed_text(speed_seeds), "speed_periods_s": list(periods),
                   "duration_s": duration, "contact_model": contact_model or "scenario's",
                   "estimator_overrides": settings["estimator_overrides"], "k": k,
                   "machine": machine()},
        **summarise(runs, speed),
        "runs": runs,
        "speed_runs": speed,
        "wall_time_s": time.perf_counter() - start,
    }
    return bench


def _seed_text(seeds) -> str:
    seeds = list(seeds)
    if seeds and seeds == list(range(seeds[0], seeds[-1] + 1)) and len(seeds) > 1:
        return f"{seeds[0]}–{seeds[-1]}"
    return ", ".join(str(s) for s in seeds)


def run_calibration(names, seeds, ks, *, processes=None, duration=None, progress=True,
                    contact_model="", estimator_overrides=None) -> dict:
    """The clean runs at each knob k (``bench_cases.calibration_scales``) and the smallest
    k whose 3σ coverage reaches the target in every scenario."""
    overrides = dict(estimator_overrides or {})
    jobs = [RunJob(name, seed, estimator_scales=cases.calibration_scales(k), duration=duration,
                   label=f"k={k:g}", contact_model=contact_model,
                   estimator_overrides=overrides)
            for k in ks for name in names for seed in seeds]
    runs = run_all(jobs, processes=processes, progress=progress, desc="calibrate")
    rows = {}
    for k in ks:
        for name in names:
            mine = [r for r in runs if r["case"] == f"k={k:g}" and r["scenario"] == name]
            rows.setdefault(f"{k:g}", {})[name] = aggregate(mine)
    covered = [k for k in ks if all(rows[f"{k:g}"][n]["inside_3sigma_fraction"]
                                    >= cases.COVERAGE_TARGET for n in names)]
    best = min(covered) if covered else max(
        ks, key=lambda k: min(rows[f"{k:g}"][n]["inside_3sigma_fraction"] for n in names))
    return {"config": {"scenarios": list(names), "seeds": _seed_text(seeds), "ks": list(ks),
                       "contact_model": contact_model or "scenario's",
                       "estimator_overrides": overrides,
                       "sigmas_times_k": list(cases.CALIBRATED_SIGMAS),
                       "densities_times_k2": list(cases.CALIBRATED_DENSITIES),
                       "coverage_target": cases.COVERAGE_TARGET},
            "rows": rows, "recommended_k": best, "target_met": bool(covered), "runs": runs}


def _write(out: Path, stem: str, data: dict, text: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomically((out / f"{stem}.json"), json.dumps(data, indent=2) + "\n")
    write_text_atomically((out / f"{stem}.md"), text)
    print(text)
    print(f"wrote {out / f'{stem}.json'} and {out / f'{stem}.md'}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="drake-inhand bench",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="*", default=None, help="default: all")
    parser.add_argument("--seeds", default=None, help=f"clean seeds (default "
                        f"{cases.CLEAN_SEEDS}; with --calibrate {cases.CALIBRATION_SEEDS})")
    parser.add_argument("--fault-seeds", default=cases.FAULT_SEEDS)
    parser.add_argument("--faults", nargs="*", default=None, choices=list(cases.FAULT_CASES)[1:],
                        help="fault cases (default: all)")
    parser.add_argument("--speed-seeds", default=cases.SPEED_SEEDS)
    parser.add_argument("--periods", nargs="*", type=float, default=list(cases.SPEED_PERIODS),
                        help="estimator periods (s) of the speed runs")
    parser.add_argument("--duration", type=float, default=None,
                        help="sim time of every run (s; default: each scenario's)")
    parser.add_argument("--jobs", type=int, default=None, help="processes (default: cores)")
    parser.add_argument("--out", type=Path, default=Path("out/bench"),
                        help="folder of bench.json and bench.md")
    parser.add_argument("--results", type=Path, default=None,
                        help="write the tables, each with its command, into this results file "
                             "(docs/results.md), keeping the notes after its end marker")
    parser.add_argument("--readme", type=Path, default=None,
                        help="put the headline table into this README between its bench "
                             "markers")
    parser.add_argument("--from-json", type=Path, default=None, metavar="FILE",
                        help="render the tables of a finished bench (its bench.json) without "
                             "running anything: to stdout, --results and --readme")
    parser.add_argument("--calibrate", action="store_true",
                        help="run the Q/R calibration instead (writes calibration.json/.md)")
    parser.add_argument("--ks", nargs="*", type=float, default=list(cases.CALIBRATION_KS),
                        help="calibration knobs k")
    parser.add_argument("--long-run", type=int, default=None, metavar="STEPS",
                        help="run the long run of STEPS estimator steps instead (one scenario, "
                        "default fingertip_grasp, whose --duration is one half cycle; writes "
                        "long_run.json/.md; exit status 1 if it fails)")
    parser.add_argument("--contact-model", choices=CONTACT_MODELS, default="",
                        help="the simulator's contact model in place of each scenario's")
    parser.add_argument("--estimator", action="append", default=[], metavar="FIELD=VALUE",
                        help="set an estimator setting (SI) in every run, e.g. "
                             "detection_torque=raw; repeatable")
    parser.add_argument("--k", type=float, default=None,
                        help="the bench at this calibration knob k, not CALIBRATED_K "
                             f"({CALIBRATED_K:g})")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    return parser


# The options that choose what is run (and where bench.md goes): --from-json runs nothing.
RUN_OPTIONS = ("scenarios", "seeds", "fault_seeds", "faults", "speed_seeds", "periods",
               "duration", "jobs", "out", "calibrate", "ks", "long_run", "contact_model",
               "estimator", "k")


def _docs(args) -> list[str]:
    """The docs options given: '--results', '--readme'."""
    return [flag for flag, value in (("--results", args.results), ("--readme", args.readme))
            if value is not None]


def _check_docs(args) -> None:
    """Before any run: the docs files can take the tables."""
    if args.results is not None:
        report.check_results(args.results)
    if args.readme is not None:
        report.check_readme(args.readme)


def _publish(bench: dict, args) -> None:
    if args.results is not None:
        report.write_results(args.results, bench)
        print(f"wrote {args.results}")
    if args.readme is not None:
        report.update_readme(args.readme, report.format_headline(bench))
        print(f"updated {args.readme}")


def render(args, parser) -> int:
    """--from-json: the tables of a finished bench, written again."""
    given = ["--" + dest.replace("_", "-") for dest in RUN_OPTIONS
             if getattr(args, dest) != parser.get_default(dest)]
    if given:
        raise ValueError(f"--from-json only renders the tables of {args.from_json} (to stdout, "
                         f"--results and --readme); leave out {', '.join(given)}")
    bench = report.load_bench(args.from_json)
    if _docs(args):
        report.require_defaults(bench["config"], f"{' and '.join(_docs(args))} (the runs of "
                                f"{args.from_json})")
    _check_docs(args)
    print(report.format_markdown(bench))
    _publish(bench, args)
    return 0


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.from_json is not None:
        return render(args, parser)
    names = args.scenarios or scenario_names()
    docs = _docs(args)
    if docs and (args.calibrate or args.long_run is not None):
        raise ValueError(f"{' and '.join(docs)} take the bench's tables; --calibrate and "
                         "--long-run write theirs into --out only")
    if docs:
        report.require_defaults({"contact_model": args.contact_model or "scenario's",
                                 "estimator_overrides": args.estimator, "k": args.k},
                                " and ".join(docs))
    if args.contact_model and args.long_run is not None:
        raise ValueError("--long-run simulates with its scenario's contact model; "
                         "--contact-model is for the bench and the calibration")
    if (args.estimator or args.k is not None) and args.long_run is not None:
        raise ValueError("--long-run runs the estimator's defaults; --estimator and --k are "
                         "for the bench (and --estimator for the calibration)")
    if args.k is not None and args.calibrate:
        raise ValueError("--calibrate runs every k of --ks; --k is for the bench")
    overrides = estimator_overrides(args.estimator, names, "the bench")
    if args.k is not None:
        cases.calibration_scales(args.k)  # a bad knob fails before any run starts
    if args.long_run is not None and args.calibrate:
        raise ValueError("--long-run and --calibrate are two different runs: give one")
    if args.long_run is not None:
        if args.scenarios is not None and len(args.scenarios) != 1:
            raise ValueError(f"--long-run replays one scenario; --scenarios gave "
                             f"{len(args.scenarios)}")
        result = run_long(args.long_run, scenario_name=names[0] if args.scenarios else
                          "fingertip_grasp", grasp_duration=args.duration,
                          progress=not args.quiet)
        _write(args.out, "long_run", result, format_long_run(result))
        return 1 if long_run_verdict(result) else 0
    if args.calibrate:
        seeds = parse_seeds(args.seeds or cases.CALIBRATION_SEEDS, "--seeds")
        calibration = run_calibration(names, seeds, args.ks, processes=args.jobs,
                                      duration=args.duration, progress=not args.quiet,
                                      contact_model=args.contact_model,
                                      estimator_overrides=overrides)
        _write(args.out, "calibration", calibration, report.format_calibration(calibration))
        return 0
    faults = list(cases.FAULT_CASES)[1:] if args.faults is None else args.faults
    clean_seeds = parse_seeds(args.seeds or cases.CLEAN_SEEDS, "--seeds")
    fault_seeds = parse_seeds(args.fault_seeds, "--fault-seeds") if faults else []
    if not set(fault_seeds) <= set(clean_seeds):
        raise ValueError(f"--fault-seeds {args.fault_seeds}: each fault run is compared with "
                         f"the clean run of its seed, so they must be among --seeds "
                         f"{args.seeds or cases.CLEAN_SEEDS}")
    _check_docs(args)  # before the hours of runs, not after
    bench = run_bench(names, clean_seeds, fault_seeds, faults,
                      parse_seeds(args.speed_seeds, "--speed-seeds") if args.periods else [],
                      args.periods, processes=args.jobs, duration=args.duration,
                      progress=not args.quiet, contact_model=args.contact_model,
                      estimator_overrides=overrides, k=args.k)
    _write(args.out, "bench", bench, report.format_markdown(bench))
    print(f"bench took {bench['wall_time_s'] / 60:.1f} min")
    _publish(bench, args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
