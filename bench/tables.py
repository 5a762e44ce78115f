"""Results tables: the paper's report for the paper grid (:mod:`bench.paper.report`), a results table
for any other grid, and the peers beside ours."""

from __future__ import annotations

import json
import math
from typing import Any

from bench.paper import PAPER_PLANTS
from bench.paper.report import format_csv, format_markdown, load
from bench.results import Provenance

__all__ = [
    "format_csv",
    "format_grid_markdown",
    "format_markdown",
    "format_peers_markdown",
    "is_paper_grid",
    "load",
    "peer_records",
]


def _fmt_num(v: Any, fmt: str) -> str:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return "-"
    return "-" if math.isnan(f) else format(f, fmt)


def format_grid_markdown(rows: dict[str, dict[str, Any]], prov: Provenance | None) -> str:
    """A results table of any grid: one line per run (robot, scenario with its loop delay, controller) with
    ISE, max |e|, saturation, compute median / p99 and status, grouped by robot and disturbance."""
    lines = [f"# Results of grid `{prov.grid if prov else '?'}`", ""]
    if prov is not None:
        v = ", ".join(f"{k} {val}" for k, val in prov.versions.items())
        lines += [
            f"{prov.n_runs} runs (hash {prov.grid_hash}); commit {prov.commit}; {v}; CPU {prov.cpu} "
            f"({prov.cores} cores); Python {prov.python}.",
            "",
        ]
    header = (
        "| robot | dist | ref | Tc [ms] | delay [samples] | controller | status | ISE [rad² s] | "
        "max abs e [mrad] | saturated [%] | median [µs] | p99 [µs] | fallbacks |"
    )
    lines += [header, "|---|---|---|---:|---:|---|---|---:|---:|---:|---:|---:|---:|"]
    order = sorted(
        rows.values(), key=lambda r: (r["robot"], r["dist"], r["ref"], r["Tc"], r["label"], r["delay"])
    )
    for r in order:
        status = r["status"] + (f" ({r['reason'][:60]})" if r["status"] == "failed" and r["reason"] else "")
        ctl = r["label"].split(" | ")[0]
        lines.append(
            f"| {r['robot']} | {r['dist']} | {r['ref']} | {_fmt_num(r['Tc'] * 1e3, 'g')} | {r['delay']} | "
            f"{ctl} | {status} | "
            f"{_fmt_num(r['ise'], '.4g')} | {_fmt_num(r['max_abs_error'] * 1e3, '.2f')} | "
            f"{_fmt_num(r['saturation_fraction'] * 100, '.1f')} | {_fmt_num(r['compute_us_median'], '.0f')} | "
            f"{_fmt_num(r['compute_us_p99'], '.0f')} | {r['fallbacks']} |"
        )
    text = "\n".join(lines) + "\n"
    peers = format_peers_markdown(peer_records(rows))
    return text + ("\n" + peers if peers else "")


def is_paper_grid(prov: Provenance | None) -> bool:
    """Whether a results folder holds the paper grid (on either plant)."""
    return prov is None or prov.grid in PAPER_PLANTS


PEER_REFERENCE = {"casadi-ipopt": "mpc-no", "casadi-sqp": "mpc-no", "do-mpc": "mpc-no", "casadi-rti": "mpc-npln"}
"""The controller of ours each peer is compared with: the converged peers solve MPC-NO's problem; the
real-time iteration (one QP per sample) is compared with MPC-NPLn (one QP per sample too)."""
PEER_TOLERANCE = {"mpc-no": 1e-3, "mpc-npln": 1e-2}
"""Relative ISE agreement expected of a peer with ours (0.1 % for converged peers, 1 % for RTI)."""


def peer_records(rows: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """For every run of a peer: ours (the same scenario and options) and the relative ISE difference."""
    from controllers.peers.crocoddyl_mpc import SAME_TASK
    from controllers.registry import entries

    known = entries()
    peers = {a for a, e in known.items() if "peer" in e.capabilities}

    def key(r: dict[str, Any]) -> tuple:
        cfg = json.loads(r["config"])
        ctl = cfg["controller"]
        return (json.dumps(cfg["scenario"], sort_keys=True), ctl.get("N"), ctl.get("Nu"), ctl.get("t_ref"), ctl.get("delay"))

    ours = {(r["algo"], key(r)): r for r in rows.values() if r["algo"] in PEER_TOLERANCE}
    out = []
    for r in rows.values():
        if r["algo"] not in peers:
            continue
        ref_algo = PEER_REFERENCE.get(r["algo"], "mpc-no")
        mine = ours.get((ref_algo, key(r)))
        ise, ise_ours = float(r["ise"]), (float(mine["ise"]) if mine else math.nan)
        rel = (ise - ise_ours) / ise_ours if mine and ise_ours else math.nan
        out.append(
            {
                "peer": r["algo"], "ours": ref_algo, "ref": r["ref"], "dist": r["dist"], "Nu": int(r["Nu"]),
                "ise": ise, "ise_ours": ise_ours, "rel": rel, "status": r["status"],
                "within": (abs(rel) <= PEER_TOLERANCE[ref_algo])
                if not (math.isnan(rel) or SAME_TASK in known[r["algo"]].capabilities)
                else None,
                "median_us": float(r["compute_us_median"]),
                "median_us_ours": float(mine["compute_us_median"]) if mine else math.nan,
            }
        )
    return sorted(out, key=lambda d: (d["ref"], d["dist"], d["Nu"], d["peer"]))


def format_peers_markdown(records: list[dict[str, Any]]) -> str:
    """The peers beside ours: ISE, relative difference, whether within the expected agreement, speed."""
    if not records:
        return ""
    lines = [
        "## Peers beside ours",
        "",
        "Converged peers (casadi-ipopt, casadi-sqp, do-mpc) against our MPC-NO, within 0.1 %; the real-time "
        "iteration casadi-rti against our MPC-NPLn, within 1 %. Same-task peers (Crocoddyl, mim-solvers) pose "
        "another problem for the same task: no agreement is expected of them (-).",
        "",
        "| ref | dist | Nu | peer | ISE peer | ISE ours | ours | rel. diff | within | median µs peer | median µs ours |",
        "|---|---|---:|---|---:|---:|---|---:|:-:|---:|---:|",
    ]
    for d in records:
        within = {True: "yes", False: "NO", None: "-"}[d["within"]]
        lines.append(
            f"| {d['ref']} | {d['dist']} | {d['Nu']} | {d['peer']} | {d['ise']:.5g} | {d['ise_ours']:.5g} | "
            f"{d['ours']} | {d['rel'] * 100:+.4f} % | {within} | {d['median_us']:.0f} | {d['median_us_ours']:.0f} |"
        )
    n_ok = sum(1 for d in records if d["within"])
    n_expected = sum(1 for d in records if d["within"] is not None)
    same_task = "" if n_expected == len(records) else f" ({len(records) - n_expected} same-task runs: none expected)"
    lines += ["", f"{n_ok} of {n_expected} peer runs within the expected agreement{same_task}.", ""]
    return "\n".join(lines) + "\n"
