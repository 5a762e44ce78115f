"""The command line: run, sweep, tables, golden, perf, view, figures (argparse subcommands)."""

from __future__ import annotations

import argparse
import json
import math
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
        raise EddmError(f"{field}: must be one number or {count} comma-separated numbers, got {text!r}")
    return vals if len(vals) != 1 or count is None else (vals[0],) * count


def _add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--algo", required=True, choices=ALGORITHMS, help="controller")
    p.add_argument("--ref", default="cubic", choices=REFERENCES, help="reference shape (default cubic)")
    p.add_argument(
        "--dist",
        default="Cf",
        metavar="DIST",
        help=f"disturbance: {', '.join(DISTURBANCES)} (aliases none, Zu, P1); default Cf",
    )
    p.add_argument(
        "--tc", type=float, default=0.005, help="sampling period Tc [s], a multiple of 1e-4 (default 0.005)"
    )
    p.add_argument("--delay", default="0", help="computational delay: 0, Tc or D samples (default 0)")
    p.add_argument("--plant", default="mujoco", choices=PLANTS, help="simulated plant (default mujoco)")
    p.add_argument("--levels", default=None, help="reference levels 'q1,q2;q1,q2;q1,q2' [rad]")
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
        "--solver", default=None, help="MPC-NPLn QP solver: proxsuite (default) or a qpsolvers name"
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


def spec_from_args(a: argparse.Namespace):
    """Build the RunSpec of `bench run` arguments (raises EddmError on bad values)."""
    from bench.runner import RunSpec

    Tc = a.tc
    kwargs: dict[str, Any] = {
        "ref": a.ref,
        "dist": canonical_disturbance(a.dist),
        "Tc": Tc,
        "delay": parse_delay(a.delay, Tc),
        "plant": a.plant,
    }
    if a.levels is not None:
        kwargs["levels"] = parse_levels(a.levels)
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
            opts[field] = _floats(text, name.replace("_", "-"))
    if a.no_disturbance_model:
        opts["disturbance_model"] = False
    if a.delay_unaware:
        opts["delay_aware"] = False
    if a.anti_windup:
        opts["anti_windup"] = True
    spec = RunSpec.make(a.algo, scen, **opts)
    spec.resolved()
    return spec


def _cmd_run(a: argparse.Namespace) -> int:
    from bench.runner import run, validate

    spec = spec_from_args(a)
    validate(spec)
    result = run(spec)
    m = result.metrics
    if a.rrd or a.spawn:
        from bench import rerun_log

        rerun_log.log_run(result, rrd=a.rrd, spawn=a.spawn)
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
            "rt_margin": m["compute_us"]["rt_margin"],
            "wall_s": result.wall_s,
            "config": spec.resolved(),
        }
        print(json.dumps(doc, indent=1, default=float))
    else:
        c = m["compute_us"]
        print(spec.label())
        print(f"  status   {result.status}{': ' + result.reason if result.reason else ''}")
        print(f"  ISE      {m['ise']:.6g}  (q1 {m['ise_per_joint'][0]:.4g}, q2 {m['ise_per_joint'][1]:.4g})")
        print(
            f"  max|e|   {m['max_abs_error'][0]:.4g}, {m['max_abs_error'][1]:.4g} rad; "
            f"overshoot {m['overshoot_pct']:.2f} %"
        )
        print(f"  saturated {m['saturation_fraction'] * 100:.1f} % of samples; fallbacks {m['fallbacks']}")
        print(
            f"  compute  median {c['median']:.1f} us, p99 {c['p99']:.1f} us, max {c['max']:.1f} us; "
            f"real-time margin Tc/p99 = {c['rt_margin']:.0f}"
        )
    return 0 if result.status == "ok" else 1


def _cmd_sweep(a: argparse.Namespace) -> int:
    from bench.grid import resolve_grid
    from bench.sweep import sweep
    from bench.tables import format_markdown

    name, specs = resolve_grid(a.grid)
    out = Path(a.out) if a.out else Path("results") / name
    on_result = None
    rec = None
    if a.rrd:
        from bench import rerun_log

        rec = rerun_log.SweepRecorder(a.rrd)
        on_result = rec.add
    try:
        rows = sweep(
            specs, out, grid=name, jobs=a.jobs, resume=a.resume, progress=not a.quiet, on_result=on_result
        )
    finally:
        if rec is not None:
            rec.close()
    failed = [r for r in rows if r["status"] != "ok"]
    print(f"{len(rows)} runs -> {out / 'runs.csv'} ({len(failed)} failed)", file=sys.stderr)
    for r in failed:
        print(f"  failed: {r['label']}: {r['reason']}", file=sys.stderr)
    if name in PAPER_PLANTS:
        from bench.tables import load

        by_id, prov = load(out)
        text = format_markdown(by_id, prov)
        (out / "tables.md").write_text(text)
        print(text)
    else:
        for r in rows:
            print(f"{r['label']}: ISE {r['ise']:.6g} {r['status']}")
    return 0


def _cmd_tables(a: argparse.Namespace) -> int:
    from bench.tables import format_csv, format_markdown, load

    results = Path(a.results)
    if not (results / "runs.csv").exists():
        raise EddmError(
            f"results: no runs.csv in {results}; run `python -m bench sweep` first or pass --results DIR"
        )
    rows, prov = load(results)
    print(format_markdown(rows, prov) if a.format == "md" else format_csv(rows, prov), end="")
    return 0


def _cmd_golden(a: argparse.Namespace) -> int:
    from bench import golden

    if a.results:
        from bench.results import ResultsFile

        entries = golden.from_rows(ResultsFile(Path(a.results) / "runs.csv").read())
    else:
        entries = golden.compute(golden.paper_specs(), jobs=a.jobs, progress=True)
    if a.update:
        golden.write(entries)
        print(f"wrote {len(entries)} runs to {golden.GOLDEN_PATH}")
        return 0
    lines = golden.diff(entries, golden.read())
    if not a.results or len(entries) == len(golden.read()):
        lines += golden.diff_claims(entries, golden.read_claims())
    if lines:
        print(f"{len(lines)} ISE values moved by more than {golden.RTOL:g} relative:")
        print("\n".join(lines))
        return 1
    print(f"all {len(entries)} ISE values equal the golden file to {golden.RTOL:g} relative")
    return 0


def _cmd_perf(a: argparse.Namespace) -> int:
    if a.what in ("plants", "all"):
        from bench import perf_plants

        print(perf_plants.format_rows(perf_plants.run(repeats=a.repeats)))
    if a.what in ("controllers", "all"):
        from bench import perf_controllers

        print(perf_controllers.format_rows(perf_controllers.run(samples=a.samples)))
    return 0


def _cmd_view(a: argparse.Namespace) -> int:
    from bench import rerun_log

    return int(rerun_log.view(a.file) or 0)


def _cmd_figures(a: argparse.Namespace) -> int:
    from bench.figures import make_figures

    for path in make_figures(a.out, a.jobs):
        print(path)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    p = _Parser(
        prog="python -m bench",
        description="EDDM arm benchmark: MPC-NO/NPLn/NPLa and CTC-PID, "
        "reproducing the paper's Tables 1-5 on a MuJoCo plant.",
    )
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser(
        "run", help="one closed-loop run", description="Simulate one closed-loop run and print its metrics."
    )
    _add_run_args(r)
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.add_argument("--rrd", default=None, help="save a Rerun recording to this file")
    r.add_argument("--spawn", action="store_true", help="stream to a Rerun viewer")
    r.set_defaults(func=_cmd_run)

    s = sub.add_parser("sweep", help="many runs (default: every cell of the paper's Tables 1-5)")
    s.add_argument(
        "--grid",
        default="paper",
        help="'paper' (default; MuJoCo plant), 'paper-euler' (the paper's Euler plant) or a TOML grid file",
    )
    s.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    s.add_argument("--out", default=None, help="output folder (default results/GRID)")
    s.add_argument("--resume", action="store_true", help="keep finished runs in --out and run the rest")
    s.add_argument("--rrd", default=None, help="write every run into this Rerun file")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_sweep)

    t = sub.add_parser("tables", help="print Tables 1-5 from sweep results")
    t.add_argument("--results", default="results/paper", help="results folder (default results/paper)")
    t.add_argument("--format", default="md", choices=("md", "csv"))
    t.set_defaults(func=_cmd_tables)

    g = sub.add_parser("golden", help="check (default) or --update the golden ISE file of the paper grid")
    g.add_argument("--update", action="store_true", help="rewrite tests/golden/paper_ise.json")
    g.add_argument("--results", default=None, help="take the ISE values from this results folder")
    g.add_argument("--jobs", type=int, default=2)
    g.set_defaults(func=_cmd_golden)

    f = sub.add_parser("perf", help="speed benchmarks (plants, controllers)")
    f.add_argument("--what", default="all", choices=("plants", "controllers", "all"))
    f.add_argument("--repeats", type=int, default=5, help="plant benchmark repeats")
    f.add_argument("--samples", type=int, default=2000, help="controller steps per algorithm")
    f.set_defaults(func=_cmd_perf)
    v = sub.add_parser("view", help="open a .rrd recording in the Rerun viewer")
    v.add_argument("file", help=".rrd written by run --rrd or sweep --rrd")
    v.set_defaults(func=_cmd_view)

    fg = sub.add_parser("figures", help="draw the paper's Figures 5-12 as PNGs (needs the figures extra)")
    fg.add_argument("--out", default="figures", help="output folder (default figures)")
    fg.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    fg.set_defaults(func=_cmd_figures)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; EddmError and bad arguments give a one-line error and exit code 2."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "jobs", 1) is not None and getattr(args, "jobs", 1) < 1:
        parser.error(f"--jobs: must be a whole number >= 1, got {args.jobs}")
    try:
        return int(args.func(args) or 0)
    except EddmError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("interrupted; finished runs are kept (use --resume)\n")
        return 130
