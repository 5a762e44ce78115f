"""A robustness study described in TOML: controllers x scenarios x seeded perturbation samples.

Format (every key is checked; an unknown key or a value out of range is a one-line
:class:`models.errors.ConfigError` naming it and its valid range)::

    name = "eddm-robustness"            # used in reports and provenance (default: the file name)
    robots = ["eddm"]                   # eddm | menagerie:NAME[/ENTRY] | mjcf:PATH
    algorithms = ["paper"]              # names, or the groups "paper" and "peers" (installed peers)

    [[scenarios]]                       # each crossed with every robot and algorithm (default: one,
    ref = "cubic"                       # the defaults); keys as in a sweep grid's [base]
    dist = "Cf"

    [options.mpc-npln]                  # controller options of one algorithm (optional)
    Nu = 2

    [montecarlo]
    samples = 250                       # per perturbation class, each with index 0..samples-1
    seed = 2026
    combined = true                     # also a class 'combined' drawing every perturbation at once

    [montecarlo.model]                  # one table per perturbation kind: a class of its own
    scale = { dist = "lognormal", median = 1.0, sigma = 0.1, min = 0.7, max = 1.4 }
    [montecarlo.delay]
    delay = { dist = "uniform", min = 0.0, max = 0.004 }    # [s]
    jitter = 0.001                                          # a number is a fixed value

    [criteria]
    settle_window = 0.25                # [s] max |e| is taken over the last settle_window of a run
    max_error = 0.02                    # [rad] success: that max |e| below this, status ok or degraded

    [cluster]                           # options of dask_jobqueue.SLURMCluster (--slurm-jobs)
    cores = 1
    memory = "2GB"

The perturbation kinds and their parameters are listed in :mod:`bench.study.perturbations`.
Every (robot, scenario, algorithm) is also run once unperturbed, as class ``nominal``: the
reference of the ISE ratio. Runs are generated lazily (:meth:`Study.items`); a run's id is its
unperturbed spec's id (computed once per spec) with ``/CLASS/INDEX``.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.runner import RunSpec, is_checked, unchecked_reason
from bench.study.perturbations import KINDS, NOMINAL_CLASS, Perturbations
from models.errors import ConfigError
from models.validation import check_output_name

TOP_KEYS = ("name", "robots", "algorithms", "scenarios", "options", "montecarlo", "criteria", "cluster")
MONTECARLO_KEYS = ("samples", "seed", "combined")
MAX_SAMPLES = 10_000_000
"""Most samples per class accepted."""
GROUPS = ("paper", "peers")
"""Algorithm groups: the registry's entries with the capability 'paper' or 'peer'."""


@dataclass(frozen=True)
class Criteria:
    """How a run is judged (applied by the summary; only ``settle_window`` shapes the rows)."""

    settle_window: float = 0.25
    """[s] ``max_abs_error_settled`` is the largest |e| over the last settle_window of a run."""
    max_error: float = 0.02
    """[rad] a run succeeds when its status is ok or degraded and max_abs_error_settled < max_error."""

    @staticmethod
    def parse(table: Any) -> Criteria:
        """The [criteria] table (missing keys take the defaults)."""
        if not isinstance(table, Mapping):
            raise ConfigError(f"criteria: must be a table, got {table!r}")
        unknown = sorted(set(table) - {"settle_window", "max_error"})
        if unknown:
            raise ConfigError(f"criteria.{unknown[0]}: unknown key; valid: max_error, settle_window")
        out = {}
        for key, hi, unit in (("settle_window", 600.0, "[s]"), ("max_error", 100.0, "[rad]")):
            if key in table:
                v = table[key]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 < v <= hi):
                    raise ConfigError(f"criteria.{key}: must be a number in (0, {hi:g}] {unit}, got {v!r}")
                out[key] = float(v)
        return Criteria(**out)


@dataclass(frozen=True)
class Item:
    """One run of a study: the unperturbed spec (by index), the class and the sample index."""

    base: int
    cls: str
    index: int


@dataclass(frozen=True)
class Study:
    """A parsed, validated study."""

    name: str
    text: str
    """The TOML text it was read from (kept in provenance and the Parquet metadata)."""
    samples: int
    seed: int
    combined: bool
    perturbations: Perturbations
    bases: tuple[RunSpec, ...]
    """Every (robot, scenario, algorithm), unperturbed, in study order."""
    base_ids: tuple[str, ...]
    """Their run ids (computed once)."""
    criteria: Criteria = field(default_factory=Criteria)
    cluster: dict[str, Any] = field(default_factory=dict)
    source: str = ""
    """Where it was read from."""

    @property
    def classes(self) -> tuple[str, ...]:
        """The perturbation classes (one per kind, then 'combined'), nominal not included."""
        return self.perturbations.classes(self.combined)

    @property
    def n_runs(self) -> int:
        """How many runs the study has: each base once nominal, then samples x classes."""
        return len(self.bases) * (1 + self.samples * len(self.classes))

    def with_samples(self, samples: int) -> Study:
        """The same study with another number of samples per class (a cut, or an extension)."""
        return _replace(self, samples=_check_samples(samples, "samples"))

    def run_id(self, item: Item) -> str:
        """The row id of an item: ``BASE_ID/CLASS/INDEX``."""
        return f"{self.base_ids[item.base]}/{item.cls}/{item.index}"

    def item_of(self, run_id: str) -> Item:
        """The item of a row id ``BASE_ID/CLASS/INDEX`` (ConfigError if it is not one of this study's)."""
        base_id, _, rest = str(run_id).partition("/")
        cls, _, index = rest.partition("/")
        classes = (NOMINAL_CLASS, *self.classes)
        if base_id not in self.base_ids or cls not in classes or not index.isdigit():
            raise ConfigError(
                f"replay: {run_id!r} is not a run of study {self.name!r}; run ids look like "
                f"{self.base_ids[0]}/{classes[-1]}/0 (see the summary's worst samples or the run_id column)"
            )
        return Item(self.base_ids.index(base_id), cls, int(index))

    def items(self, done: frozenset[str] | set[str] = frozenset()) -> Iterator[Item]:
        """Every run not in ``done``, lazily: nominal runs first, then sample by sample, class by class."""
        classes = self.classes
        bases = range(len(self.bases))
        ids = self.base_ids
        for b in bases:
            if f"{ids[b]}/{NOMINAL_CLASS}/0" not in done:
                yield Item(b, NOMINAL_CLASS, 0)
        for i in range(self.samples):
            for c in classes:
                for b in bases:
                    if not done or f"{ids[b]}/{c}/{i}" not in done:
                        yield Item(b, c, i)

    def identity(self) -> str:
        """A hash of everything that determines the rows (not samples, max_error, name or cluster)."""
        doc = {
            "seed": self.seed,
            "combined": self.combined,
            "perturbations": {
                k: {p: [d.kind, d.a, d.b, d.lo, d.hi] for p, d in v.items()}
                for k, v in self.perturbations.kinds.items()
            },
            "bases": list(self.base_ids),
            "settle_window": self.criteria.settle_window,
        }
        text = json.dumps(doc, sort_keys=True, default=repr)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def sample_columns(self) -> tuple[str, ...]:
        """Every sampled value's column, over all robots of the study, in kind and parameter order."""
        seen: dict[str, None] = {}
        robots = {s.scenario.robot: s.scenario.robot_obj for s in self.bases}
        for robot in robots.values():
            for c in self.perturbations.columns(robot):
                seen.setdefault(c, None)
        order = {f"{k}.{p.name}": i for i, (k, p) in enumerate((k, p) for k in KINDS for p in KINDS[k])}

        def key(col: str) -> tuple[int, int]:
            parts = col.split(".")
            return order[".".join(parts[:2])], int(parts[2]) if len(parts) > 2 else 0

        return tuple(sorted(seen, key=key))


def study_order(text: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(classes, algorithms) of a study's TOML text in study order, without loading its robots."""
    data = tomllib.loads(text)
    mc = data.get("montecarlo", {})
    classes = tuple(k for k in KINDS if k in mc) + (("combined",) if mc.get("combined") else ())
    try:
        algos = tuple(_algorithms(_str_list(data, "algorithms", ["paper"])))
    except ConfigError:  # a controller not installed here: its rows still count, after the others
        algos = ()
    return classes, algos


def _replace(study: Study, **changes: Any) -> Study:
    import dataclasses

    return dataclasses.replace(study, **changes)


def _check_samples(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_SAMPLES:
        raise ConfigError(f"{where}: must be a whole number in [1, {MAX_SAMPLES}], got {value!r}")
    return value


def _str_list(data: Mapping[str, Any], key: str, default: list[str]) -> list[str]:
    value = data.get(key, default)
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
        raise ConfigError(f"{key}: must be a non-empty list of names, got {value!r}")
    return value


def _algorithms(names: list[str]) -> list[str]:
    from controllers.registry import algorithms, entries

    out: list[str] = []
    for name in names:
        if name in GROUPS:
            cap = "paper" if name == "paper" else "peer"
            group = [n for n, e in entries().items() if cap in e.capabilities]
        elif name in algorithms():
            group = [name]
        else:
            valid = ", ".join(GROUPS + algorithms())
            raise ConfigError(f"algorithms: unknown algorithm {name!r}; valid: {valid}")
        out.extend(a for a in group if a not in out)
    if not out:
        raise ConfigError(f"algorithms: {names!r} selects no installed controller")
    return out


def parse_study(text: str, source: str = "<study>", default_name: str = "study") -> Study:
    """Parse and validate a study from TOML text (see the module docstring)."""
    from bench.grid import spec_from_values
    from models.robots import load_robot

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"study: {source} is not valid TOML: {exc}") from None
    unknown = sorted(set(data) - set(TOP_KEYS))
    if unknown:
        raise ConfigError(f"{unknown[0]}: unknown top-level key of a study; valid: {', '.join(TOP_KEYS)}")
    name = data.get("name", default_name)
    check_output_name("name", name, "results/robust/NAME")
    robots = _str_list(data, "robots", ["eddm"])
    algos = _algorithms(_str_list(data, "algorithms", ["paper"]))
    scenarios = data.get("scenarios", [{}])
    if isinstance(scenarios, Mapping):
        scenarios = [scenarios]
    if not isinstance(scenarios, list) or not scenarios or not all(isinstance(s, Mapping) for s in scenarios):
        raise ConfigError("scenarios: must be one or more [[scenarios]] tables")
    options = data.get("options", {})
    if not isinstance(options, Mapping) or not all(isinstance(v, Mapping) for v in options.values()):
        raise ConfigError("options: must hold one table of controller options per algorithm, [options.ALGO]")
    extra = sorted(set(options) - set(algos))
    if extra:
        raise ConfigError(f"options.{extra[0]}: not an algorithm of this study; valid: {', '.join(algos)}")

    mc = data.get("montecarlo")
    if not isinstance(mc, Mapping):
        raise ConfigError(
            "montecarlo: missing; a study needs [montecarlo] with samples, seed and perturbations"
        )
    for key in ("samples", "seed"):
        if key not in mc:
            raise ConfigError(f"montecarlo.{key}: missing")
    samples = _check_samples(mc["samples"], "montecarlo.samples")
    seed = mc["seed"]
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise ConfigError(f"montecarlo.seed: must be a whole number in [0, 2^63), got {seed!r}")
    combined = mc.get("combined", False)
    if not isinstance(combined, bool):
        raise ConfigError(f"montecarlo.combined: must be true or false, got {combined!r}")
    tables = {k: v for k, v in mc.items() if k not in MONTECARLO_KEYS}
    for k, v in tables.items():
        if k not in KINDS:
            valid = ", ".join((*MONTECARLO_KEYS, *KINDS))
            raise ConfigError(f"montecarlo.{k}: unknown key; valid: {valid}")
        if not isinstance(v, Mapping):
            raise ConfigError(f"montecarlo.{k}: must be a table of parameters, [montecarlo.{k}]")
    perturbations = Perturbations.parse(tables)
    if not perturbations.kinds:
        raise ConfigError(f"montecarlo: no perturbation tables; add one of {', '.join(KINDS)}")
    criteria = Criteria.parse(data.get("criteria", {}))
    cluster = data.get("cluster", {})
    if not isinstance(cluster, Mapping):
        raise ConfigError("cluster: must be a table of dask_jobqueue.SLURMCluster options")

    bases: list[RunSpec] = []
    for r in robots:
        try:
            robot = load_robot(r)
        except ConfigError as exc:
            raise ConfigError(f"robots: {exc}") from None
        perturbations.check_robot(robot)
        for i, scen in enumerate(scenarios):
            if "algo" in scen or "robot" in scen:
                raise ConfigError(
                    f"scenarios[{i}]: set robots and algorithms at the top level, not in a scenario"
                )
            for a in algos:
                spec = spec_from_values(
                    {**scen, "robot": robot.key, "algo": a, **options.get(a, {})}, f"scenarios[{i}]"
                )
                sc = spec.scenario
                if sc.delay_source != "fixed":
                    raise ConfigError(
                        f"scenarios[{i}]: delay_source: a study takes the fixed delay only, got "
                        f"{sc.delay_source!r} (the perturbed plant is stepped once per control interval, "
                        "and its rows must replay bit for bit)"
                    )
                if "payload" in perturbations.kinds and sc.payload is not None:
                    raise ConfigError(
                        f"scenarios[{i}]: dist {sc.dist!r} already carries a payload; the payload "
                        "perturbation "
                        "needs a scenario without one"
                    )
                if not is_checked(sc):
                    raise ConfigError(
                        f"scenarios[{i}]: t_end: every run of a study must be checked, but "
                        f"{unchecked_reason(sc)} (its runs would all be 'unchecked')"
                    )
                if criteria.settle_window >= sc.t_end:
                    raise ConfigError(
                        f"criteria.settle_window: {criteria.settle_window:g} s is not shorter than the run "
                        f"({sc.t_end:g} s)"
                    )
                if "pulses" in perturbations.kinds:
                    d = perturbations.kinds["pulses"].get("duration")
                    if d is not None and d.support()[1] >= sc.t_end:
                        raise ConfigError(
                            f"montecarlo.pulses.duration: must be shorter than the run ({sc.t_end:g} s)"
                        )
                bases.append(spec)
    ids = tuple(s.run_id() for s in bases)
    if len(set(ids)) != len(ids):
        raise ConfigError("scenarios: two scenarios give the same runs; remove the duplicate")
    return Study(
        name=name.strip(),
        text=text,
        samples=samples,
        seed=int(seed),
        combined=combined,
        perturbations=perturbations,
        bases=tuple(bases),
        base_ids=ids,
        criteria=criteria,
        cluster=dict(cluster),
        source=source,
    )


def load_study(path: str | Path) -> Study:
    """Read and validate a study file (ConfigError naming the file or the key on any problem)."""
    from models.files import read_text

    path = Path(path)
    text = read_text(path, "study")
    return parse_study(text, str(path), path.stem)
