"""The robustness leaderboard of a study (Markdown) and its figures, rebuilt from the results alone.

:func:`write_report` reads a study folder's Parquet rows and their schema metadata (the study's
TOML and criteria), recomputes the summary (:mod:`bench.study.summary`) and writes:

- ``leaderboard.md``: the overall ranking, a ranking per perturbation class with the class's
  distributions, and how to replay each worst sample;
- ``NAME_ise_ratio.png``: box plots of the ISE ratio per class and controller (log scale);
- ``NAME_success_vs_magnitude.png``: success rate against the sample's perturbation magnitude
  (in [0, 1], the largest drawn deviation relative to its distribution's span), per class;
- ``NAME_worst.png``: the tracking error of each controller's worst sample, replayed from its
  seed and index (skipped with ``replay=False``).

matplotlib (the ``figures`` extra) is imported only here, with the Agg backend.
"""

from __future__ import annotations

import json
import math
import tomllib
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from bench.study.perturbations import KINDS, NOMINAL_CLASS
from bench.study.spec import Criteria, parse_study, study_order
from bench.study.store import read_provenance, read_table, study_metadata
from bench.study.summary import STATUSES, ranking, row_arrays, summarize
from models.errors import ConfigError, EddmError

LEADERBOARD_FILE = "leaderboard.md"
MAGNITUDE_BINS = 5
"""Equal bins of the perturbation magnitude [0, 1] in the success-rate figure."""
COLORS = ("#4073bf", "#d99933", "#4ca050", "#c83c3c", "#8c564b", "#17a5be", "#da70b4", "#a0a028")


def _fmt(v: float, spec: str = ".3g") -> str:
    return "–" if v is None or not math.isfinite(v) else format(v, spec)


def _pct(v: float) -> str:
    return "–" if not math.isfinite(v) else f"{100 * v:.1f} %"


def _describe(value: Any) -> str:
    if not isinstance(value, dict):
        return f"{value:g}" if isinstance(value, (int, float)) else str(value)
    kind = value.get("dist")
    rest = ", ".join(f"{k} {v:g}" for k, v in value.items() if k != "dist")
    return f"{kind}({rest})"


def format_leaderboard(
    name: str,
    summary: list[dict[str, Any]],
    criteria: Criteria,
    montecarlo: dict[str, Any],
    prov: dict[str, Any] | None,
    n_rows: int,
    figures: list[str],
    replay_hint: str,
) -> str:
    """The leaderboard Markdown (see the module docstring)."""
    ranks = ranking(summary)
    classes = list(dict.fromkeys(g["perturbation"] for g in summary))
    samples = max((g["runs"] for g in summary), default=0)
    lines = [f"# Robustness leaderboard: {name}", ""]
    lines.append(
        f"{n_rows} runs: {len(ranks)} controllers x {len(classes)} perturbation classes, up to {samples} "
        f"runs per controller and class (seed {montecarlo.get('seed')}), plus one nominal run per "
        "controller, robot and scenario. "
        "Every class perturbs the plant only; the controllers keep the nominal model."
    )
    lines.append("")
    lines.append(
        f"**Success**: status ok or degraded, and max |e| over the joints in the last "
        f"{criteria.settle_window:g} s of the run below {criteria.max_error:g} rad. **ISE ratio**: the run's "
        "ISE over the same controller's nominal ISE (same robot and scenario). Ranking: mean success rate "
        "over the classes (each class weighs the same), then the geometric mean of the median ISE ratios."
    )
    if prov:
        v = prov.get("versions", {})
        engines = ", ".join(
            f"{s.get('engine')} ({len(s.get('workers', {}))} workers, {s.get('runs', 0)} runs in "
            f"{_fmt(s.get('wall_s') or math.nan, '.0f')} s)"
            for s in prov.get("sessions", [])
        )
        lines += [
            "",
            f"Produced by commit {prov.get('commit')}, eddm-bench {v.get('eddm-bench')}, "
            f"mujoco {v.get('mujoco')}, numpy {v.get('numpy')}, on {prov.get('cpu')} ({prov.get('cores')} "
            f"cores); engine: {engines or 'unknown'}.",
        ]
    lines += ["", "## Overall", ""]
    head = ["rank", "controller", "mean success", "weakest class (success)", "ISE ratio p50, geometric mean"]
    lines += _table(
        [*head, "unstable", "failed"],
        "rlrlrrr",
        [
            [
                r["rank"],
                r["algo"],
                _pct(r["success_mean"]),
                f"{r['weakest_class']} ({_pct(r['success_min'])})",
                _fmt(r["ise_ratio_p50_geomean"]),
                r["unstable"],
                r["failed"],
            ]
            for r in ranks
        ],
    )
    for cls in classes:
        groups = [g for g in summary if g["perturbation"] == cls]
        groups.sort(key=lambda g: (-g["success_rate"], _finite_or_inf(g["ise_ratio_p50"])))
        lines += ["", f"## {cls}", ""]
        kinds = list(KINDS) if cls == "combined" else [cls]
        described = [
            f"{k}: " + ", ".join(f"{p} = {_describe(d)}" for p, d in montecarlo[k].items())
            for k in kinds
            if isinstance(montecarlo.get(k), dict)
        ]
        if described:
            lines += ["Drawn: " + "; ".join(described) + ".", ""]
        head = [
            "rank",
            "controller",
            "success",
            "ISE ratio p50",
            "p90",
            "p99",
            "max \\|e\\| settled p90 [rad]",
        ]
        rows = []
        for i, g in enumerate(groups):
            w = g["worst"]
            rows.append(
                [
                    i + 1,
                    g["algo"],
                    _pct(g["success_rate"]),
                    _fmt(g["ise_ratio_p50"]),
                    _fmt(g["ise_ratio_p90"]),
                    _fmt(g["ise_ratio_p99"]),
                    _fmt(g["max_abs_error_settled_p90"]),
                    _pct(g["saturation_mean"]),
                    " / ".join(str(g["statuses"][s]) for s in STATUSES),
                    f"`{w['run_id']}` ({w['seed']}): {w['status']}, ratio {_fmt(w['ise_ratio'])}",
                ]
            )
        lines += _table(
            [*head, "saturation", "ok / degraded / unstable / failed", "worst sample (seed)"],
            "rlrrrrrrll",
            rows,
        )
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"![{f}]({f})" for f in figures]
    lines += [
        "",
        "## Replaying a sample",
        "",
        "Every row is reproducible from the study seed, the class and the sample index alone:",
        "",
        "```bash",
        replay_hint,
        "```",
        "",
    ]
    return "\n".join(lines)


def _finite_or_inf(v: float) -> float:
    return v if math.isfinite(v) else math.inf


def _table(head: list[str], align: str, rows: list[list[Any]]) -> list[str]:
    """Markdown table lines; ``align`` has one 'l' or 'r' per column."""
    rule = ["---:" if a == "r" else "---" for a in align]
    return ["| " + " | ".join(str(c) for c in row) + " |" for row in (head, rule, *rows)]


def _plt():  # noqa: ANN202
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise EddmError('figures: the report figures need matplotlib; pip install -e ".[figures]"') from None
    return plt


def _grid(n: int) -> tuple[int, int]:
    cols = min(3, n)
    return (n + cols - 1) // cols, cols


def figure_ise_ratio(
    cols: dict[str, np.ndarray], classes: list[str], algos: list[str], path: Path, title: str
) -> Path:
    """Box plots of the ISE ratio per class (a panel each) and controller (log scale)."""
    plt = _plt()
    rows, ncols = _grid(len(classes))
    fig, axes = plt.subplots(rows, ncols, figsize=(4.2 * ncols, 3.2 * rows), squeeze=False)
    for ax, cls in zip(axes.flat, classes, strict=False):
        data, labels = [], []
        for a in algos:
            m = (cols["perturbation"] == cls) & (cols["algo"] == a)
            r = cols["ise_ratio"][m]
            r = r[np.isfinite(r) & (r > 0)]
            data.append(r if len(r) else np.array([math.nan]))
            bad = int((m & ~np.isin(cols["status"], ("ok", "degraded"))).sum())
            labels.append(a + (f"\n({bad} bad)" if bad else ""))
        ax.boxplot(data, tick_labels=labels, showfliers=True, flierprops={"markersize": 2})
        finite = np.concatenate([d[np.isfinite(d)] for d in data])
        if len(finite) and finite.max() > 10.0 * finite.min():  # log scale only over a decade or more
            ax.set_yscale("log")
        ax.axhline(1.0, color="0.5", lw=0.8, ls="--")
        ax.set_title(cls, fontsize=10)
        ax.tick_params(axis="x", labelsize=7, rotation=30)
        ax.set_ylabel("ISE / nominal ISE", fontsize=8)
    for ax in list(axes.flat)[len(classes) :]:
        ax.set_visible(False)
    fig.suptitle(f"{title}: ISE ratio per perturbation class", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_success(
    cols: dict[str, np.ndarray], classes: list[str], algos: list[str], path: Path, title: str
) -> Path:
    """Success rate against perturbation magnitude, per class (a panel each), a line per controller."""
    plt = _plt()
    rows, ncols = _grid(len(classes))
    fig, axes = plt.subplots(rows, ncols, figsize=(4.2 * ncols, 3.0 * rows), squeeze=False)
    edges = np.linspace(0.0, 1.0, MAGNITUDE_BINS + 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    for ax, cls in zip(axes.flat, classes, strict=False):
        for i, a in enumerate(algos):
            m = (cols["perturbation"] == cls) & (cols["algo"] == a)
            mag, ok = cols["magnitude"][m], cols["success"][m]
            b = np.clip(np.digitize(mag, edges[1:-1]), 0, MAGNITUDE_BINS - 1)
            rate = [ok[b == k].mean() if (b == k).any() else math.nan for k in range(MAGNITUDE_BINS)]
            ax.plot(
                centres, np.asarray(rate) * 100, "o-", color=COLORS[i % len(COLORS)], label=a, ms=3, lw=1.2
            )
        ax.set_ylim(-3, 103)
        ax.set_xlim(0, 1)
        ax.set_title(cls, fontsize=10)
        ax.set_xlabel("perturbation magnitude", fontsize=8)
        ax.set_ylabel("success [%]", fontsize=8)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(classes) :]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"{title}: success rate against perturbation magnitude", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def worst_overall(cols: dict[str, np.ndarray], algo: str) -> int | None:
    """Row index of a controller's worst perturbed run over every class (as the summary's worst)."""
    from bench.study.summary import _BADNESS

    idx = np.flatnonzero((cols["algo"] == algo) & (cols["perturbation"] != NOMINAL_CLASS))
    if not len(idx):
        return None

    def badness(i: int) -> tuple:
        r = cols["ise_ratio"][i]
        return (
            not cols["success"][i],
            _BADNESS.get(str(cols["status"][i]), 9),
            r if math.isfinite(r) else math.inf,
        )

    return int(max(idx, key=badness))


def _base_remap(study, cols: dict[str, np.ndarray]) -> dict[str, str]:  # noqa: ANN001
    """Base run ids of the results -> this code's, by position, where the two differ.

    A run id hashes the resolved configuration, so a controller that gained a config field
    since the study ran has another id now; the study's bases are still the same list, in the
    order of the results' nominal rows (the compacted file is in study order).
    """
    nominal = cols["perturbation"] == NOMINAL_CLASS
    stored = list(dict.fromkeys(str(b) for b in cols["base_run_id"][nominal]))
    if set(stored) <= set(study.base_ids):
        return {}
    if len(stored) != len(study.base_ids):
        raise ConfigError(
            "report: the results' runs are not this study's any more (another number of controllers or "
            "scenarios); pass --no-replay"
        )
    return dict(zip(stored, study.base_ids, strict=True))


def figure_worst(study, cols: dict[str, np.ndarray], algos: list[str], path: Path, title: str) -> Path:  # noqa: ANN001
    """Each controller's worst sample replayed: max_j |e_j(t)| [rad] over time (log scale), a panel each."""
    from bench.study.loop import replay

    remap = _base_remap(study, cols)
    plt = _plt()
    rows, ncols = _grid(len(algos))
    fig, axes = plt.subplots(rows, ncols, figsize=(4.2 * ncols, 2.8 * rows), squeeze=False)
    for ax, (i, a) in zip(axes.flat, enumerate(algos), strict=False):
        w = worst_overall(cols, a)
        if w is None:
            ax.set_visible(False)
            continue
        base, cls, index = str(cols["run_id"][w]).split("/")
        with warnings.catch_warnings(), np.errstate(all="ignore"):  # a diverging run warns; its row says why
            warnings.simplefilter("ignore", RuntimeWarning)
            result, _ = replay(study, f"{remap.get(base, base)}/{cls}/{index}")
            e = np.abs(result.q_ref - result.q)
            worst = np.nanmax(np.where(np.isfinite(e), e, np.nan), axis=1)
        ax.semilogy(result.t, np.maximum(worst, 1e-9), color=COLORS[i % len(COLORS)], lw=1)
        for j in range(e.shape[1]):
            ax.semilogy(result.t, np.maximum(e[:, j], 1e-9), color="0.6", lw=0.5, alpha=0.6)
        stored, again = float(cols["ise"][w]), float(result.metrics["ise"])
        same = stored == again or (math.isnan(stored) and math.isnan(again))
        note = "" if same else f"; replay \u0394ISE {abs(again / stored - 1):.0e}"
        ax.set_title(f"{a}: {cls}#{index} ({result.status}{note})", fontsize=9)
        ax.set_xlabel("t [s]", fontsize=8)
        ax.set_ylabel("|e| [rad]", fontsize=8)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(algos) :]:
        ax.set_visible(False)
    fig.suptitle(
        f"{title}: the worst sample of each controller (max over joints; grey: each joint)", fontsize=11
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(
    results: Path, out: Path | None = None, replay: bool = True, study_path: str | None = None
) -> list[Path]:
    """Write the leaderboard and figures of the study folder ``results`` into ``out`` (default: ``results``).

    Only the Parquet rows and their metadata are read (provenance.json, if present, adds the
    versions and engine to the header); the worst samples are replayed from the study text in
    the metadata. Returns the paths written.
    """
    results = Path(results)
    out = Path(out) if out else results
    if not results.is_dir():
        raise ConfigError(f"report: {results} is not a folder of study results (robust --out); give one")
    table = read_table(results)
    meta = study_metadata(results)
    criteria = Criteria(**json.loads(meta["criteria"]))
    name = meta.get("study_name", "study")
    montecarlo = tomllib.loads(meta["study_toml"]).get("montecarlo", {})
    summary = summarize(table, criteria, order=study_order(meta["study_toml"]))
    if not summary:
        raise ConfigError(f"results: {results} holds no perturbed runs yet")
    cols = row_arrays(table, criteria)
    out.mkdir(parents=True, exist_ok=True)  # only once the results are known to be readable
    classes = list(dict.fromkeys(g["perturbation"] for g in summary))
    algos = list(dict.fromkeys(g["algo"] for g in summary))
    slug = name.replace(" ", "_")
    written = [
        figure_ise_ratio(cols, classes, algos, out / f"{slug}_ise_ratio.png", name),
        figure_success(cols, classes, algos, out / f"{slug}_success_vs_magnitude.png", name),
    ]
    if replay:
        try:
            study = parse_study(meta["study_toml"], "results metadata", name)
        except ConfigError as exc:
            raise ConfigError(
                f"report: cannot rebuild the study to replay its worst samples ({exc}); "
                "make its robots loadable (e.g. MENAGERIE_ROOT) or pass --no-replay"
            ) from None
        written.append(figure_worst(study, cols, algos, out / f"{slug}_worst.png", name))
    prov = read_provenance(results)
    source = (prov or {}).get("source", "")
    study_file = study_path or (source if source and Path(source).is_file() else str(results / "study.toml"))
    hint = f"python -m bench robust --study {study_file} --replay RUN_ID [--rrd run.rrd]"
    text = format_leaderboard(
        name,
        summary,
        criteria,
        montecarlo,
        read_provenance(results),
        len(table),
        [p.name for p in written],
        hint,
    )
    md = out / LEADERBOARD_FILE
    md.write_text(text)
    return [md, *written]
