"""``python -m bench robust``: run a study, write its leaderboard, or replay one of its samples."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

ROBUST_HELP = """\
examples:
  python -m bench robust --study studies/eddm_robustness.toml --jobs 2
  python -m bench robust --study studies/eddm_robustness.toml --samples 20 --out results/cut   # a cut
  python -m bench robust --study FILE --engine dask --local 4
  python -m bench robust --study FILE --engine dask --address tcp://HOST:8786 --import my_controllers
  python -m bench robust --study FILE --engine dask --slurm-jobs 20   # options: [cluster]
  python -m bench robust --report results/robust/eddm-robustness --report-out docs/robustness
  python -m bench robust --study FILE --replay BASE_ID/CLASS/INDEX --rrd worst.rrd

exit codes: 0 done (failed or unstable runs are results, not errors); 2 bad input (nothing is
run or written), or --out / --report-out cannot be written (a full disk: the rows written
before are kept, continue with --resume); 130 interrupted by SIGINT, 143 by SIGTERM (finished
rows are kept: continue with --resume); 141 stdout is a closed pipe
"""


MAX_TASK_SECONDS = 3600.0  # [s]
"""Longest work per task accepted (--task-seconds)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of the robust subcommand."""
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument(
        "--study", metavar="FILE", help="the study (TOML) to run, or to replay from with --replay"
    )
    what.add_argument(
        "--report", metavar="DIR", help="write the leaderboard and figures of a study's results"
    )
    p.add_argument("--out", default=None, help="output folder (default results/robust/NAME)")
    p.add_argument(
        "--resume", action="store_true", help="keep the rows in --out and run the rest (failed runs again)"
    )
    p.add_argument(
        "--samples", type=int, default=None, help="samples per class instead of the study's (a cut)"
    )
    p.add_argument(
        "--engine", default="pool", choices=("pool", "dask"), help="where runs execute (default pool)"
    )
    p.add_argument("--jobs", type=int, default=2, help="pool: worker processes (default 2)")
    p.add_argument("--address", default=None, help="dask: an existing scheduler, tcp://HOST:8786")
    p.add_argument("--local", type=int, default=None, metavar="N", help="dask: a LocalCluster of N workers")
    p.add_argument(
        "--slurm-jobs", type=int, default=None, metavar="N", help="dask: N SLURM jobs (dask-jobqueue)"
    )
    p.add_argument(
        "--import",
        dest="imports",
        action="append",
        default=[],
        metavar="MODULE",
        help="import this module in the driver and every worker first (your controllers; repeatable)",
    )
    p.add_argument(
        "--no-source-check",
        action="store_true",
        help="accept workers whose project source differs from the driver's (package versions must match)",
    )
    p.add_argument("--task-seconds", type=float, default=5.0, help="work per task [s] (default 5)")
    p.add_argument(
        "--run-timeout",
        type=float,
        default=None,
        metavar="S",
        help="pool: time limit of every run [s]; a run over it is a failed row ('timed out') and its worker "
        "is replaced (default: 300 s + 2 ms per unit of the run's expected cost)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument(
        "--replay", default=None, metavar="RUN_ID", help="with --study: run this row again and print it"
    )
    p.add_argument("--rrd", default=None, help="with --replay: save a Rerun recording")
    p.add_argument(
        "--report-out", default=None, metavar="DIR", help="with --report: write here (default: DIR)"
    )
    p.add_argument("--no-replay", action="store_true", help="with --report: skip the worst-trajectory figure")
    from bench.cli import add_max_memory

    add_max_memory(p)


def _raise_interrupt(signum: int, frame: object) -> None:
    exc = KeyboardInterrupt(signal.Signals(signum).name)
    exc.signum = signum  # type: ignore[attr-defined]
    raise exc


def main(a: argparse.Namespace) -> int:
    """Dispatch --study (run or --replay) and --report."""
    import math

    from models.errors import ConfigError

    if a.report:
        from bench.cli import check_output_dir
        from bench.study.report import write_report

        if a.report_out:
            check_output_dir(a.report_out, "report-out")
        try:
            for path in write_report(
                Path(a.report), Path(a.report_out) if a.report_out else None, replay=not a.no_replay
            ):
                print(path)
        except OSError as exc:
            raise ConfigError(f"report-out: cannot write the report: {exc.strerror or exc}") from None
        return 0
    if not (math.isfinite(a.task_seconds) and 0 < a.task_seconds <= MAX_TASK_SECONDS):
        raise ConfigError(
            f"task-seconds: must be a number in (0, {MAX_TASK_SECONDS:g}] [s], got {a.task_seconds}"
        )
    from bench.study.spec import load_study
    from bench.study.tasks import check_imports

    check_imports(tuple(a.imports))
    study = load_study(a.study)
    if a.samples is not None:
        study = study.with_samples(a.samples)
    if a.replay:
        return _replay(study, a.replay, a.rrd)
    from bench.study.driver import run_study
    from bench.study.engines import make_engine
    from bench.study.summary import format_summary

    engine = make_engine(
        a.engine,
        a.jobs,
        a.address,
        a.local,
        a.slurm_jobs,
        study.cluster,
        tuple(a.imports),
        not a.no_source_check,
        a.run_timeout,
    )
    out = Path(a.out) if a.out else Path("results") / "robust" / study.name
    # SIGINT and SIGTERM stop the study with every finished row kept (also in a background job, which
    # starts with SIGINT ignored), as for sweeps
    old = {sig: signal.signal(sig, _raise_interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        outcome = run_study(
            study, out, engine, resume=a.resume, progress=not a.quiet, task_seconds=a.task_seconds
        )
    except OSError as exc:  # the disk filled, the folder went away: the part files written are kept
        import errno

        if exc.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.ENOENT, errno.EIO):
            raise
        raise ConfigError(
            f"out: cannot write to {out}: {exc.strerror or exc}; the rows written before are kept "
            "(make room, then continue with --resume)"
        ) from None
    except KeyboardInterrupt as exc:
        signum = getattr(exc, "signum", signal.SIGINT)
        print(
            f"interrupted ({signal.Signals(signum).name}); finished rows are kept in {out} "
            "(continue with --resume)",
            file=sys.stderr,
        )
        return 128 + signum
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    print(
        f"{outcome.runs_this_session} runs in {outcome.wall_s:.1f} s ({outcome.rate:.1f} rows/s) "
        f"-> {out / 'runs.parquet'}",
        file=sys.stderr,
    )
    print(format_summary(outcome.summary, study.criteria))
    return 0


def _replay(study, run_id: str, rrd: str | None) -> int:  # noqa: ANN001
    from bench.study.loop import replay, settled_error

    result, sample = replay(study, run_id)
    m = result.metrics
    doc = {
        "run_id": run_id,
        "label": result.spec.label(),
        "status": result.status,
        "reason": result.reason,
        "ise": m["ise"],
        "max_abs_error": m["max_abs_error"],
        "max_abs_error_settled": settled_error(result, study.criteria.settle_window),
        "saturation_fraction": m["saturation_fraction"],
        "perturbation": sample.cls,
        "sample": sample.index,
        "seed": sample.seed,
        "magnitude": sample.magnitude,
        "sampled": sample.flat,
    }
    print(json.dumps(doc, indent=1, default=float))
    if rrd:
        from bench.rerun import log_run

        log_run(result, rrd=rrd)
    return 0
