"""The command line: run, sweep, tables, golden, perf, view, figures (argparse subcommands)."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from bench.paper import PAPER_PLANTS
from bench.scenarios import (
    DISTURBANCES,
    PLANTS,
    REFERENCES,
    Scenario,
    canonical_disturbance,
    parse_delay,
    parse_levels,
)
from controllers.registry import ALGORITHMS
from models.errors import EddmError


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line and exit with code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(2)


def _floats(text: str, field: str, count: int | None = 2) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if not vals or (count is not None and len(vals) not in (1, count)) or not all(map(math.isfinite, vals)):
        what = "finite numbers separated by commas" if count is None else f"one number or {count} numbers"
        raise EddmError(f"{field}: must be {what}, got {text!r}")
    return vals if len(vals) != 1 or count is None else (vals[0],) * count


def _existing_ancestor(p: Path) -> Path:
    anc = p.parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    return anc


def _probe_write(folder: Path, field: str, target: Path) -> None:
    import tempfile

    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        why = exc.strerror or exc
        raise EddmError(f"{field}: cannot write {target}: {why}; choose another --{field}") from None


def check_output_file(path: str, field: str) -> None:
    """Raise EddmError unless ``path`` can be written as a file (checked before a run; nothing is left)."""
    p = Path(path)
    if p.is_dir():
        raise EddmError(f"{field}: {p} is a folder; give a file name such as run.rrd")
    if p.exists():
        if not os.access(p, os.W_OK):
            raise EddmError(f"{field}: cannot write {p}: permission denied; choose another --{field}")
        return
    anc = _existing_ancestor(p)
    if not anc.is_dir():
        raise EddmError(f"{field}: cannot write {p}: {anc} is not a folder; choose another --{field}")
    _probe_write(anc, field, p)


def check_output_dir(path: str, field: str) -> None:
    """Raise EddmError unless ``path`` is (or can be created as) a writable folder; nothing is created."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise EddmError(f"{field}: {p} exists and is not a folder; choose another --{field}")
    anc = p if p.is_dir() else _existing_ancestor(p)
    if not anc.is_dir():
        raise EddmError(f"{field}: cannot write {p}: {anc} is not a folder; choose another --{field}")
    _probe_write(anc, field, p)


def _add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--algo", required=True, metavar="ALGO",
        help="controller: any registered one (the paper's: " + ", ".join(ALGORITHMS) + "; peers with the 'peers' extra)",
    )
    p.add_argument(
        "--robot", default="eddm", metavar="ROBOT",
        help="the arm: eddm (default), menagerie:NAME[/ENTRY] or mjcf:PATH",
    )
    p.add_argument("--ref", default="cubic", choices=REFERENCES, help="reference shape (default cubic)")
    p.add_argument(
        "--dist",
        default=None,
        metavar="DIST",
        help=f"disturbance: EDDM {', '.join(DISTURBANCES)} (aliases none, Zu, P1), default Cf; other arms: "
        "nominal (default) or parts of Cf, Zu, P1, payload:KG joined by '+'",
    )
    p.add_argument("--zu-torque", type=float, default=None, help="Zu torque [N m] (EDDM 4; arms 25%% of the limit)")
    p.add_argument("--zu-joint", type=int, default=None, help="Zu acts on this joint, from 1 (EDDM 2; arms 2)")
    p.add_argument(
        "--tc", type=float, default=0.005, help="sampling period Tc [s], a multiple of 1e-4 (default 0.005)"
    )
    p.add_argument(
        "--delay", default="0",
        help="computational delay: 0, Tc or D samples (default 0), or 'measured': each torque acts after the "
        "controller's own measured compute time, rounded up to whole Tp (a real-time run, not deterministic)",
    )
    p.add_argument(
        "--compute-scale", type=float, default=None, metavar="S",
        help="real-time modes: multiply each compute time by S (emulate a slower CPU; default 1)",
    )
    p.add_argument(
        "--delay-trace", default=None, metavar="FILE",
        help="real-time mode replaying recorded compute times: FILE holds one time per sample in "
        "microseconds [us] ('#' comments allowed); deterministic",
    )
    p.add_argument("--plant", default="mujoco", choices=PLANTS, help="simulated plant (default mujoco)")
    p.add_argument("--levels", default=None, help="reference levels 'q1,q2,..;q1,q2,..;..' [rad], n values each")
    p.add_argument("--changes", default=None, help="times of the reference changes [s], e.g. '0.15,1.5'")
    p.add_argument("--t-end", type=float, default=None, help="simulation horizon [s] (default 2.5)")
    p.add_argument("--N", type=int, default=None, help="MPC prediction horizon (default 12/18/26 by Tc)")
    p.add_argument("--Nu", type=int, default=None, help="MPC control horizon (default 2)")
    p.add_argument(
        "--tref",
        default=None,
        help="MPC internal reference T_ref in [0, 1) or 'none' (default 0.95 for steps)",
    )
    p.add_argument(
        "--nrlin", type=int, default=None, help="MPC-NPLa: relinearise every N_rlin samples (K1 realisation)"
    )
    p.add_argument("--psi", default=None, help="MPC output weights psi1,psi2 (default 10,10)")
    p.add_argument("--lam", default=None, help="MPC move weights lambda1,lambda2 (default 1e-4,1e-3)")
    p.add_argument("--du-max", default=None, help="MPC rate limits [N m] per sample, du1,du2")
    p.add_argument("--y-min", default=None, help="MPC soft output lower limits [rad], y1,y2")
    p.add_argument("--y-max", default=None, help="MPC soft output upper limits [rad], y1,y2")
    p.add_argument(
        "--solver", default=None, help="MPC-NO / MPC-NPLn QP solver: goldfarb-idnani (default), proxsuite, daqp or a qpsolvers name"
    )
    p.add_argument(
        "--no-disturbance-model", action="store_true", help="MPC without the state disturbance v(k)"
    )
    p.add_argument(
        "--delay-unaware", action="store_true", help="MPC ignores the loop's delay (no augmented model)"
    )
    p.add_argument("--alpha", default=None, help="CTC triple-pole alpha1,alpha2 [1/s] (18,20 / 16,16)")
    p.add_argument(
        "--tf", type=float, default=None, help="CTC-PID2dof prefilter time constant T_F [s] (0.15)"
    )
    p.add_argument("--anti-windup", action="store_true", help="CTC: anti-windup on the integral")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="set any config field of the controller (repeatable); VALUE is TOML: 3, 0.5, true, [1, 2], \"daqp\"",
    )


def parse_sets(items: list[str]) -> dict[str, Any]:
    """``--set key=value`` items as options; each value is read as TOML (a bare word is a string)."""
    import tomllib

    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise EddmError(f"set: must be KEY=VALUE with KEY a config field, got {item!r}")
        if key in out:
            raise EddmError(f"set: {key} is given twice (--set {key}=...); give each field once")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        if isinstance(value, dict):
            raise EddmError(f"set: {key}: a table is not a config value, got {text!r}")
        out[key] = tuple(value) if isinstance(value, list) else value
    return out


_FIELD_FLAGS = {
    "t_ref": "tref",
    "t_f": "tf",
    "du_max": "du-max",
    "y_min": "y-min",
    "y_max": "y-max",
    "disturbance_model": "no-disturbance-model",
    "delay_aware": "delay-unaware",
    "anti_windup": "anti-windup",
}
"""The `run` option that sets each controller field whose option name is not the field's."""


def spec_from_args(a: argparse.Namespace):
    """Build the RunSpec of `bench run` arguments (raises EddmError on bad values)."""
    from bench.runner import RunSpec
    from models.robots import load_robot

    Tc = a.tc
    robot = load_robot(a.robot)
    dist = a.dist if a.dist is not None else ("Cf" if robot.is_eddm else "nominal")
    kwargs: dict[str, Any] = {
        "robot": robot.key,
        "ref": a.ref,
        "dist": canonical_disturbance(dist, robot.key),
        "Tc": Tc,
        "plant": a.plant,
    }
    realtime = str(a.delay).strip().lower() == "measured"
    if a.delay_trace is not None:
        if realtime:
            raise EddmError("delay-trace: replays recorded compute times; do not combine it with --delay measured")
        kwargs["delay_source"], kwargs["delay_trace"] = "trace", a.delay_trace
        realtime = True
    elif realtime:
        kwargs["delay_source"] = "measured"
    kwargs["delay"] = 0 if realtime else parse_delay(a.delay, Tc)
    if a.compute_scale is not None:
        if not realtime:
            raise EddmError("compute-scale: applies to a real-time run (--delay measured or --delay-trace FILE)")
        kwargs["compute_scale"] = a.compute_scale
    has_zu = "Zu" in kwargs["dist"].split("+")
    for flag, value in (("zu-torque", a.zu_torque), ("zu-joint", a.zu_joint)):
        if value is not None and not has_zu:
            raise EddmError(
                f"{flag}: sets the Zu disturbance, but --dist {kwargs['dist']} has no Zu, so it would not "
                f"act; add Zu to --dist or leave --{flag} out"
            )
    if a.zu_torque is not None:
        kwargs["zu_torque"] = a.zu_torque
    if a.zu_joint is not None:
        if not 1 <= a.zu_joint <= robot.n:
            raise EddmError(f"zu-joint: must be a joint number in [1, {robot.n}] for {robot.key}, got {a.zu_joint}")
        kwargs["zu_joint"] = a.zu_joint - 1
    if a.levels is not None:
        kwargs["levels"] = parse_levels(a.levels, robot.n)
    if a.changes is not None:
        kwargs["t_changes"] = _floats(a.changes, "changes", count=None)
    if a.t_end is not None:
        kwargs["t_end"] = a.t_end
    scen = Scenario(**kwargs)
    given = {"N": a.N, "Nu": a.Nu, "nrlin": a.nrlin, "solver": a.solver, "t_f": a.tf}
    opts: dict[str, Any] = {k: v for k, v in given.items() if v is not None}
    if a.tref is not None:
        if a.tref.strip().lower() == "none":
            opts["t_ref"] = None
        else:
            try:
                opts["t_ref"] = float(a.tref)
            except ValueError:
                raise EddmError(f"tref: must be a number in [0, 1) or 'none', got {a.tref!r}") from None
    for name, field in (
        ("psi", "psi"),
        ("lam", "lam"),
        ("alpha", "alpha"),
        ("du_max", "du_max"),
        ("y_min", "y_min"),
        ("y_max", "y_max"),
    ):
        text = getattr(a, name)
        if text is not None:
            opts[field] = _floats(text, name.replace("_", "-"), count=robot.n)
    if a.no_disturbance_model:
        opts["disturbance_model"] = False
    if a.delay_unaware:
        opts["delay_aware"] = False
    if a.anti_windup:
        opts["anti_windup"] = True
    sets = parse_sets(a.set)
    both = sorted(set(sets) & set(opts))
    if both:
        flag = _FIELD_FLAGS.get(both[0], both[0])
        raise EddmError(
            f"{both[0]}: given twice, by --{flag} and by --set {both[0]}=...; give it once (neither wins)"
        )
    opts.update(sets)
    spec = RunSpec.make(a.algo, scen, **opts)
    spec.resolved()
    from controllers.registry import make_config
    from models.validation import check_per_joint_fields

    check_per_joint_fields(make_config(spec.algo, spec.controller_options()), robot.n, robot.key)
    return spec


def _cmd_run(a: argparse.Namespace) -> int:
    from bench.perf.controllers import critical_path
    from bench.runner import run, validate

    spec = spec_from_args(a)
    validate(spec)
    if a.rrd:  # before the run, so that a bad path loses no result
        check_output_file(a.rrd, "rrd")
    from bench.warmup import prepare

    prepare([spec])
    result = run(spec)
    m = result.metrics
    if a.rrd or a.spawn:
        _log_rerun(result, a.rrd, a.spawn)
    if a.json:
        doc = {
            "status": result.status,
            "reason": result.reason,
            "run_id": spec.run_id(),
            "label": spec.label(),
            **{
                k: m[k]
                for k in (
                    "ise",
                    "ise_per_joint",
                    "overshoot_pct",
                    "overshoot",
                    "max_abs_error",
                    "saturation_fraction",
                    "control_tv",
                    "fallbacks",
                    "iterations_mean",
                )
            },
            "compute_us": {k: m["compute_us"][k] for k in ("median", "p99", "max")},
            "critical_path_us": critical_path(result),
            "deterministic": m["deterministic"],
            "rt_margin": m["compute_us"]["rt_margin"],
            "wall_s": result.wall_s,
            "config": spec.resolved(),
        }
        print(json.dumps(doc, indent=1, default=float))
    else:
        c = m["compute_us"]
        print(spec.label())
        print(f"  status   {result.status}{': ' + result.reason if result.reason else ''}")
        per = ", ".join(f"q{j + 1} {v:.4g}" for j, v in enumerate(m["ise_per_joint"]))
        print(f"  ISE      {m['ise']:.6g}  ({per})")
        print(
            f"  max|e|   {', '.join(f'{v:.4g}' for v in m['max_abs_error'])} rad; "
            f"overshoot {m['overshoot_pct']:.2f} %"
        )
        print(f"  saturated {m['saturation_fraction'] * 100:.1f} % of samples; fallbacks {m['fallbacks']}")
        print(
            f"  compute  median {c['median']:.1f} us, p99 {c['p99']:.1f} us, max {c['max']:.1f} us; "
            f"real-time margin Tc/p99 = {c['rt_margin']:.0f}"
        )
    return RUN_EXIT_OK if result.status in ("ok", "degraded") else RUN_EXIT_BAD_RUN


def _log_rerun(result, rrd: str | None, spawn: bool) -> None:  # noqa: ANN001 - a RunResult
    """Save the run's recording to ``rrd`` and/or stream it to a viewer.

    The file is encoded in memory and written by this process through a temporary file beside it
    (Rerun's own file writer logs a full disk to stderr and may stall), so that a failed write (a
    full disk, a folder gone) is one EddmError naming --rrd and leaves neither a partial file nor
    a changed one.
    """
    from bench.rerun import app_id, log_run
    from bench.rerun.sdk import rerun_module

    if not rrd or spawn:
        log_run(result, rrd=rrd, spawn=spawn)
        return
    rr = rerun_module()
    rec = rr.RecordingStream(app_id(result.spec.scenario.robot), recording_id=result.spec.run_id())
    memory = rec.memory_recording()
    log_run(result, recording=rec)
    data = memory.drain_as_bytes()
    rec.disconnect()
    target = Path(rrd)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.part")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise EddmError(f"rrd: cannot write {target}: {exc.strerror or exc}; nothing was written") from None


RUN_EXIT_OK = 0
RUN_EXIT_BAD_RUN = 1
RUN_EXIT_CODES = """\
exit codes:
  0    the run is ok or degraded (some torques from a fallback or a hold, counted in the output)
  1    the run is unchecked (it ends too soon after its last move to check settling: the status
       line names the shortest t_end that is checked), unstable or failed (the status line says why)
  2    bad input: options, robot, memory above the cap, --rrd not writable; nothing is run (also
       when --rrd cannot be written after the run, e.g. a full disk: no partial file is left)
  141  stdout is a closed pipe (e.g. | head): stopped quietly
"""

SWEEP_EXIT_BAD_RUNS = 3
SWEEP_EXIT_CODES = """\
exit codes:
  0    every run is ok or degraded (or --allow-failures)
  2    bad input: grid, options, a run's memory above the cap, or --out (another grid's folder,
       in use by another sweep, not writable, an unreadable runs.csv with --resume); nothing is run
  3    some runs failed, are unstable or unchecked (listed on stderr, recorded in runs.csv)
  130  interrupted by SIGINT (Ctrl-C), 143 by SIGTERM: finished runs are kept, continue with --resume
  141  stdout is a closed pipe (e.g. | head): stopped quietly, finished runs are kept
"""


def _cmd_sweep(a: argparse.Namespace) -> int:
    from bench.grid import resolve_grid
    from bench.sweep import sweep
    from bench.tables import format_markdown

    name, specs = resolve_grid(a.grid, max_runs=a.max_runs)
    out = Path(a.out) if a.out else Path("results") / name
    on_result = None
    rec = None
    if a.rrd:
        from bench.rerun import SweepRecorder

        rec = SweepRecorder(a.rrd)
        on_result = rec.add
    engine = None
    if a.engine == "dask":
        from bench.study.engines import make_engine

        engine = make_engine(
            "dask", address=a.address, local=a.local, slurm_jobs=a.slurm_jobs, imports=tuple(a.import_),
            run_timeout=a.run_timeout,
        )
        info = engine.start()
        print(f"engine {info['engine']} at {info['address']}, {len(info['workers'])} workers", file=sys.stderr)
    elif a.address or a.local or a.slurm_jobs:
        raise EddmError("engine: --address, --local and --slurm-jobs need --engine dask")
    else:  # the kernels once here: the forked workers inherit them
        from bench.warmup import prepare

        prepare(specs)
    try:
        rows = sweep(
            specs, out, grid=name, jobs=a.jobs, resume=a.resume, progress=not a.quiet, on_result=on_result,
            engine=engine, run_timeout=a.run_timeout,
        )
    except KeyboardInterrupt as exc:  # SIGINT or SIGTERM: the workers are stopped, finished rows kept
        import signal

        signum = getattr(exc, "signum", signal.SIGINT)
        print(
            f"interrupted ({signal.Signals(signum).name}); finished runs are kept in {out / 'runs.csv'} "
            "(continue with --resume)",
            file=sys.stderr,
        )
        return 128 + signum
    finally:
        if rec is not None:
            rec.close()
        if engine is not None:
            engine.close()
    from bench.sweep import BAD_STATUSES

    bad = [r for r in rows if r["status"] in BAD_STATUSES]
    counts = ", ".join(f"{sum(r['status'] == s for r in rows)} {s}" for s in BAD_STATUSES)
    print(f"{len(rows)} runs -> {out / 'runs.csv'} ({counts})", file=sys.stderr)
    for r in bad:
        print(f"  {r['status']}: {r['label']}: {r['reason']}", file=sys.stderr)
    if name in PAPER_PLANTS:
        from bench.tables import load

        by_id, prov = load(out)
        text = format_markdown(by_id, prov)
        (out / "tables.md").write_text(text)
        print(text)
    else:
        from bench.tables import format_grid_markdown, load

        by_id, prov = load(out)
        text = format_grid_markdown(by_id, prov)
        (out / "tables.md").write_text(text)
        print(text)
    if bad and not a.allow_failures:
        return SWEEP_EXIT_BAD_RUNS
    return 0


def _cmd_tables(a: argparse.Namespace) -> int:
    from bench.tables import format_csv, format_grid_markdown, format_markdown, is_paper_grid, load

    results = Path(a.results)
    if not (results / "runs.csv").exists():
        raise EddmError(
            f"results: no runs.csv in {results}; run `python -m bench sweep` first or pass --results DIR"
        )
    rows, prov = load(results)
    if not is_paper_grid(prov) and a.format == "md":
        print(format_grid_markdown(rows, prov), end="")
        return 0
    print(format_markdown(rows, prov) if a.format == "md" else format_csv(rows, prov), end="")
    return 0


def _cmd_golden(a: argparse.Namespace) -> int:
    from bench.paper import golden

    problems: list[str] = []
    if a.results:
        entries, problems = golden.from_results([Path(r) for r in a.results])
    else:
        from bench.warmup import prepare

        prepare(golden.paper_specs())
        entries = golden.compute(golden.paper_specs(), jobs=a.jobs, progress=True)
    if a.update:
        if problems:
            print(f"not updating {golden.GOLDEN_PATH}: {len(problems)} problems in {' '.join(a.results)}:")
            print("\n".join(problems))
            return 1
        others = {}
        for name, env in golden.ENVIRONMENTS:
            shown = " ".join(f"{k}={v}" for k, v in env.items())
            print(f"measuring the spread: the grid again under {shown} ...", flush=True)
            others[name] = golden.rerun_in(env, jobs=a.jobs)
        entries, flips = golden.with_tolerances(entries, others)
        if flips:
            print(f"not updating {golden.GOLDEN_PATH}: {len(flips)} verdicts depend on the numeric environment:")
            print("\n".join(flips))
            return 1
        golden.write(entries, environments=tuple(name for name, _ in golden.ENVIRONMENTS))
        loose = sorted((e["rtol"], k) for k, e in entries.items() if e["rtol"] > golden.RTOL)
        print(f"wrote {len(entries)} runs to {golden.GOLDEN_PATH}; {len(loose)} need more than {golden.RTOL:g}"
              + (f" (at most {loose[-1][0]:g}: {loose[-1][1]})" if loose else ""))  # fmt: skip
        return 0
    lines = golden.check(entries, problems)
    if lines:
        print(
            f"golden check failed: {len(lines)} problems against {golden.GOLDEN_PATH.name} "
            "(every run once, each ISE to its stored tolerance):"
        )
        print("\n".join(lines))
        return 1
    golden_entries = golden.read()
    worst = max((golden.tolerance(e) for e in golden_entries.values()), default=golden.RTOL)
    print(
        f"all {len(entries)} ISE values equal the golden file to their stored tolerances "
        f"({golden.RTOL:g} to {worst:g} relative)"
    )
    return 0


PERF_MAX_SAMPLES = 1_000_000
PERF_MAX_REPEATS = 1000


def _cmd_perf(a: argparse.Namespace) -> int:
    if not 100 <= a.samples <= PERF_MAX_SAMPLES:
        raise EddmError(f"samples: must be a whole number in [100, {PERF_MAX_SAMPLES:,}], got {a.samples}")
    if not 1 <= a.repeats <= PERF_MAX_REPEATS:
        raise EddmError(f"repeats: must be a whole number in [1, {PERF_MAX_REPEATS}], got {a.repeats}")
    if a.grid_baseline is not None and not a.grid:
        raise EddmError("grid-baseline: compares the paper grid's wall time; add --grid")
    if a.grid_baseline is not None and not (Path(a.grid_baseline) / "bench" / "__init__.py").is_file():
        raise EddmError(f"grid-baseline: {a.grid_baseline} is not a checkout of this project (no bench/)")
    if a.peers:
        return _cmd_perf_peers(a)
    timed_runs = 1 if a.timed_runs is None else a.timed_runs
    if a.what in ("plants", "all"):
        from bench.perf import plants

        print(plants.format_rows(plants.run(repeats=a.repeats)))
    if a.what in ("controllers", "all"):
        from bench.perf import controllers as pc

        compile_s = pc.compile_seconds()
        rows = pc.run_all(samples=a.samples, repeats=timed_runs, arms=not a.no_arms)
        if a.json:
            print(json.dumps(rows, indent=1, default=float))
        else:
            print(pc.format_rows(rows, compile_s))
            why = None if a.no_arms else pc.arms_available()
            if why:
                print(f"(the Panda at 1 kHz is not timed: {why})")
    if a.grid:
        from bench.perf.grid import grid_wall_time

        g = grid_wall_time(jobs=2, repeats=timed_runs, baseline=a.grid_baseline)
        print(json.dumps(g, indent=1) if a.json else (
            f"paper grid ({g['runs']} runs, {g['jobs']} jobs): {g['compiled_s']:.1f} s"
        ))  # fmt: skip
        if a.grid_baseline and not a.json:
            print(
                f"against {g['baseline']} (fresh interpreters, medians): {g['baseline_s']:.1f} s, "
                f"this tree {g['current_s']:.1f} s, ratio {g['baseline_ratio']:.2f}"
            )
    return 0


def _cmd_perf_peers(a: argparse.Namespace) -> int:
    """`perf --peers`: our controllers and the peers, interleaved, then the speed targets."""
    from bench.perf import controllers as pc
    from bench.perf import peers
    from bench.perf import targets as pt
    from bench.perf.grid import grid_wall_time
    from models.robots import load_robot

    robot = load_robot(a.robot)
    dist = a.dist if a.dist is not None else ("Cf+Zu" if robot.is_eddm else "nominal")
    if a.dist is None and a.t_end is not None and a.t_end <= Scenario.zu_time:
        dist = "Cf" if robot.is_eddm else dist  # the default Zu (from 1.25 s) would not act in a shorter run
    kwargs: dict[str, Any] = {"robot": robot.key, "dist": canonical_disturbance(dist, robot.key), "plant": a.plant}
    if a.tc is not None:
        kwargs["Tc"] = a.tc
    base = Scenario(**kwargs)
    if a.t_end is not None:  # keep the reference changes that fall within the shorter run
        changes = tuple(t for t in base.t_changes if t < a.t_end)
        base = Scenario(**kwargs, t_end=a.t_end, t_changes=changes, levels=base.levels[: len(changes) + 1])
    opts = {k: v for k, v in (("N", a.N), ("Nu", a.Nu)) if v is not None}
    refs = tuple(r.strip() for r in a.refs.split(",") if r.strip())
    bad = [r for r in refs if r not in REFERENCES]
    if bad or not refs:
        raise EddmError(f"refs: must be references from {', '.join(REFERENCES)} separated by commas, got {a.refs!r}")
    compile_s = pc.compile_seconds()
    rounds = 3 if a.timed_runs is None else a.timed_runs  # --timed-runs honoured, 3 when not given
    rows = peers.peers_table(base, repeats=rounds, only=a.only, refs=refs,
                          options=opts, progress=not a.json)  # fmt: skip
    goals = pt.targets(rows, refs[0])
    arm_rows: list[dict] = []
    why = None if a.no_arms else pc.arms_available()
    if not a.no_arms and why is None:
        arm_rows = pc.run_arm_cases(repeats=rounds)
        goals += pt.arm_targets(arm_rows)
    grid = None
    if a.grid:
        grid_runs = 1 if a.timed_runs is None else a.timed_runs
        grid = grid_wall_time(jobs=2, repeats=grid_runs, baseline=a.grid_baseline)
        if a.grid_baseline:
            goals.append(pt.grid_baseline_target(grid))
    if a.json:
        out = {"peers": rows, "arms": arm_rows, "grid": grid, "targets": goals}
        print(json.dumps(out, indent=1, default=float))
        return 0
    print(f"{base.label()}; median and p99 per step [us], pooled over the interleaved rounds\n")
    print(peers.format_peers(rows))
    if arm_rows:
        print(pc.format_rows(arm_rows))
    elif why:
        print(f"(the Panda at 1 kHz is not timed: {why})")
    print(pt.format_targets(goals))
    total = sum(compile_s.values())
    print(f"Kernels' first call (compile or disk-cache load), not in the figures: {total:.2f} s")
    return 0


VIEW_EXIT_CODES = """\
exit codes:
  0  the viewer was closed (or --screenshot written)
  2  bad input: no such file, a folder, not a Rerun recording, a bad --screenshot or --size
  3  the viewer cannot start (no display: use --screenshot, xvfb-run, or open the file elsewhere)
"""


def _cmd_view(a: argparse.Namespace) -> int:
    from bench.rerun import viewer

    try:
        if a.screenshot:
            print(viewer.screenshot(a.file, a.screenshot, size=viewer.parse_size(a.size)))
            return 0
        return viewer.view(a.file)
    except viewer.ViewerError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return viewer.EXIT_NO_VIEWER
    except KeyboardInterrupt:  # Ctrl-C closes the viewer too; there is nothing to resume
        return 130


def _cmd_figures(a: argparse.Namespace) -> int:
    from bench.figures import make_figures

    check_output_dir(a.out, "out")
    for path in make_figures(a.out, a.jobs):
        print(path)
    return 0


def add_max_memory(p: argparse.ArgumentParser) -> None:
    """The --max-memory option: the per-run memory cap [GB] (bench.runner.memory_cap)."""
    from bench.runner import DEFAULT_MEMORY_CAP_GB, MEMORY_CAP_ENV

    p.add_argument(
        "--max-memory", type=float, default=None, metavar="GB",
        help=f"refuse a run whose estimated memory exceeds GB gigabytes (default {DEFAULT_MEMORY_CAP_GB:g}, "
        f"or the environment variable {MEMORY_CAP_ENV}); checked before anything runs",
    )


def _set_max_memory(gb: float | None) -> None:
    """Apply --max-memory for this command and its worker processes (through the environment)."""
    from bench.runner import MEMORY_CAP_ENV

    if gb is None:
        return
    if not (math.isfinite(gb) and gb > 0):
        raise EddmError(f"max-memory: must be a number of GB > 0, got {gb}")
    os.environ[MEMORY_CAP_ENV] = repr(float(gb))


def _output_file_arg(text: str) -> str:
    """argparse type of an output file, checked writable when the arguments are parsed (before any run)."""
    try:
        check_output_file(text, "rrd")
    except EddmError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("rrd: ")) from None
    return text


class _MaxRuns(argparse.Action):
    """``sweep --max-runs N``: N >= 1, the grid-size limit passed to :func:`bench.grid.resolve_grid`."""

    def __call__(self, parser, namespace, values, option_string=None):  # noqa: ANN001, ANN204
        if values < 1:
            parser.error(f"--max-runs: must be a whole number >= 1, got {values}")
        setattr(namespace, self.dest, values)


def _cmd_robust(a: argparse.Namespace) -> int:
    from bench.study.command import main

    return main(a)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    p = _Parser(
        prog="python -m bench",
        description="EDDM arm benchmark: MPC-NO/NPLn/NPLa and CTC-PID, "
        "reproducing the paper's Tables 1-5 on a MuJoCo plant.",
    )
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser(
        "run",
        help="one closed-loop run",
        description="Simulate one closed-loop run and print its metrics.",
        epilog=RUN_EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_run_args(r)
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.add_argument("--rrd", default=None, help="save a Rerun recording to this file")
    r.add_argument("--spawn", action="store_true", help="stream to a Rerun viewer")
    add_max_memory(r)
    r.set_defaults(func=_cmd_run)

    s = sub.add_parser(
        "sweep",
        help="many runs (default: every cell of the paper's Tables 1-5)",
        description="Run a grid of closed-loop runs in worker processes, one row per run in OUT/runs.csv\n"
        "(written as each run finishes). One sweep at a time per output folder.",
        epilog=SWEEP_EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    s.add_argument(
        "--grid",
        default="paper",
        help="'paper' (default; MuJoCo plant), 'paper-euler' (the paper's Euler plant) or a TOML grid file",
    )
    s.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    s.add_argument("--out", default=None, help="output folder (default results/GRID)")
    s.add_argument(
        "--resume",
        action="store_true",
        help="keep finished runs in --out and run the rest (failed runs again); of duplicated rows of "
        "one run the first finished one is kept and runs.csv is rewritten with one row per run",
    )
    s.add_argument(
        "--allow-failures",
        action="store_true",
        help="exit 0 even if some runs failed or are unstable (default: exit 3)",
    )
    s.add_argument(
        "--max-runs",
        type=int,
        action=_MaxRuns,
        default=None,
        metavar="N",
        help="refuse a TOML grid of more than N runs (default 20000, bench.grid.MAX_RUNS)",
    )
    s.add_argument("--rrd", default=None, type=_output_file_arg, help="write every run into this Rerun file")
    s.add_argument(
        "--engine", default="pool", choices=("pool", "dask"),
        help="pool: local worker processes (--jobs, default); dask: a Dask cluster (needs the 'cluster' extra)",
    )
    s.add_argument("--address", default=None, help="dask: an existing scheduler, tcp://HOST:8786")
    s.add_argument("--local", type=int, default=None, metavar="N", help="dask: start a LocalCluster of N workers")
    s.add_argument("--slurm-jobs", type=int, default=None, metavar="N", help="dask: N SLURM jobs (dask-jobqueue)")
    s.add_argument(
        "--import", dest="import_", action="append", default=[], metavar="MODULE",
        help="dask: import this module on every worker (users' controllers), repeatable",
    )
    s.add_argument(
        "--run-timeout", type=float, default=None, metavar="S",
        help="time limit of every run [s]; a run over it is a failed row ('timed out') and its worker is "
        "replaced (default: 300 s + 2 ms per unit of the run's expected cost, bench.workers.default_timeout)",
    )
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    add_max_memory(s)
    s.set_defaults(func=_cmd_sweep)

    t = sub.add_parser("tables", help="print Tables 1-5 from sweep results")
    t.add_argument("--results", default="results/paper", help="results folder (default results/paper)")
    t.add_argument("--format", default="md", choices=("md", "csv"))
    t.set_defaults(func=_cmd_tables)

    g = sub.add_parser(
        "golden",
        help="check (default) or --update the golden ISE file of the paper grid",
        description="Compare our ISE of every run of the paper grid (both plants) with "
        "tests/golden/paper_ise.json: every run must be there exactly once, with its ISE within the relative "
        "tolerance stored with it. --update reruns the grid under the numeric environments of "
        "bench.paper.golden.ENVIRONMENTS (other BLAS kernels, numba's generic CPU, libm without FMA) and "
        "stores each run's tolerance: max(1e-9, 10 x the spread seen).",
        epilog="exit codes:\n  0  every run equals the golden file\n  1  a run moved, is missing, "
        "duplicated or unparsable, or a claim changed its verdict\n  2  bad input: the --results folder "
        "or its runs.csv cannot be read",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    g.add_argument(
        "--update",
        action="store_true",
        help="rewrite tests/golden/paper_ise.json, with tolerances measured under other numeric environments",
    )
    g.add_argument(
        "--results",
        nargs="+",
        default=None,
        metavar="DIR",
        help="take the ISE values from these results folders (sweeps' --out), e.g. results/paper "
        "results/paper-euler: together they must hold every golden run exactly once",
    )
    g.add_argument("--jobs", type=int, default=2)
    g.set_defaults(func=_cmd_golden)

    f = sub.add_parser("perf", help="speed benchmarks (plants, controllers)")
    f.add_argument("--what", default="all", choices=("plants", "controllers", "all"))
    f.add_argument("--repeats", type=int, default=5, help="plant benchmark repeats")
    f.add_argument("--samples", type=int, default=2000, help="controller steps per algorithm (>= 100)")
    f.add_argument(
        "--timed-runs", type=int, default=None,
        help="timed runs per controller, the fastest kept (default 1); --peers: rounds (default 3)",
    )
    f.add_argument(
        "--no-arms", action="store_true",
        help="skip the 7-DOF Panda at Tc = 1 ms (with --peers: its MPC cases and their 1 kHz targets)",
    )
    f.add_argument("--json", action="store_true", help="print the controller rows as JSON")
    f.add_argument(
        "--peers", action="store_true",
        help="our controllers and the peers (CasADi, do-mpc), interleaved over --timed-runs rounds (default 3) "
        "on cubic and step references, then the speed targets; the scenario options below apply",
    )
    f.add_argument("--only", default=None, help="--peers: comma-separated controllers (labels or algorithms)")
    f.add_argument("--refs", default="cubic,step", help="--peers: references (default cubic,step)")
    f.add_argument("--robot", default="eddm", help="--peers: the arm (default eddm)")
    f.add_argument(
        "--dist", default=None,
        help="--peers: disturbance (EDDM default Cf+Zu, or Cf with --t-end <= 1.25 s; arms nominal)",
    )
    f.add_argument("--tc", type=float, default=None, help="--peers: sampling period [s] (default 0.005)")
    f.add_argument("--t-end", type=float, default=None, help="--peers: simulation horizon [s] (default 2.5)")
    f.add_argument("--plant", default="mujoco", choices=PLANTS, help="--peers: plant (default mujoco)")
    f.add_argument("--N", type=int, default=None, help="--peers: MPC prediction horizon (default by Tc)")
    f.add_argument("--Nu", type=int, default=None, help="--peers: MPC control horizon (default 2)")
    f.add_argument(
        "--grid", action="store_true",
        help="also time the paper grid (74 runs, 2 jobs) on the python and the compiled kernels "
        "(with --peers: and check the throughput target)",
    )
    f.add_argument(
        "--grid-baseline", default=None, metavar="DIR",
        help="with --grid: also time the grid against another checkout of this project (e.g. a git "
        "worktree of the commit to compare with), each sweep in a fresh interpreter, alternating",
    )
    f.set_defaults(func=_cmd_perf)
    v = sub.add_parser(
        "view", help="open a .rrd recording in the Rerun viewer", epilog=VIEW_EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    v.add_argument("file", help=".rrd written by run --rrd or sweep --rrd")
    v.add_argument(
        "--screenshot", default=None, metavar="PNG",
        help="write a picture of the viewer to PNG and exit (under xvfb-run when there is no display)",
    )
    v.add_argument("--size", default="1600x1000", help="--screenshot: window size in logical pixels")
    v.set_defaults(func=_cmd_view)

    fg = sub.add_parser("figures", help="draw the paper's Figures 5-12 as PNGs (needs the figures extra)")
    fg.add_argument("--out", default="figures", help="output folder (default figures)")
    fg.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    fg.set_defaults(func=_cmd_figures)

    from bench.study.command import ROBUST_HELP, add_arguments

    rb = sub.add_parser(
        "robust",
        help="robustness studies: seeded Monte Carlo perturbations of the plant, Parquet rows, leaderboard",
        description="Run a robustness study (TOML), write its leaderboard and figures, or replay one sample.",
        epilog=ROBUST_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(rb)
    rb.set_defaults(func=_cmd_robust)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; EddmError and bad arguments give a one-line error and exit code 2."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "jobs", 1) is not None and getattr(args, "jobs", 1) < 1:
        parser.error(f"--jobs: must be a whole number >= 1, got {args.jobs}")
    try:
        _set_max_memory(getattr(args, "max_memory", None))
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # here, so that a closed pipe is seen now and not at interpreter exit
        return code
    except EddmError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("interrupted; finished runs are kept (use --resume)\n")
        return 130
    except BrokenPipeError:  # `... | head`: the reader has gone; stop quietly, as Unix tools do
        _silence_stdout()
        return EXIT_BROKEN_PIPE


EXIT_BROKEN_PIPE = 128 + 13
"""Exit code when stdout is a pipe whose reader has gone (128 + SIGPIPE: as a Unix tool killed by it)."""


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's last flush does not raise again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
