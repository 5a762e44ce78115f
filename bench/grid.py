"""Grids of runs: the paper's, or one described in a TOML file (any parameter can be swept)."""

from __future__ import annotations

import itertools
import math
import os
import tomllib
from pathlib import Path
from typing import Any

from bench.paper import PAPER_PLANTS, paper_grid
from bench.runner import RunSpec, validate
from bench.scenarios import Scenario, canonical_disturbance, parse_delay, parse_levels
from controllers.registry import algorithms, entry, make_config, unused_options
from models.errors import ConfigError
from models.files import read_text
from models.robots import Robot, load_robot
from models.validation import check_output_name, check_per_joint_fields

MAX_RUNS = 20_000
"""Largest grid a TOML file may describe (``sweep --max-runs`` raises it for one sweep)."""

SCENARIO_KEYS: dict[str, tuple[type, ...]] = {
    "robot": (str,),
    "ref": (str,),
    "dist": (str,),
    "tc": (float, int),
    "delay": (int, str),
    "plant": (str,),
    "levels": (str, list),
    "t_changes": (list,),
    "t_move": (float, int),
    "t_end": (float, int),
    "zu_torque": (float, int),
    "zu_time": (float, int),
    "zu_joint": (int,),
    "payload_distance": (float, int),
    "delay_source": (str,),
    "compute_scale": (float, int),
    "delay_trace": (str,),
}
"""Scenario keys a grid may set, with their TOML types (zu_joint counts from 1, as on the CLI).

The real-time keys are those of ``bench run``: ``delay_source`` is ``"fixed"`` (the sample delay
``delay``, the default), ``"measured"`` (``--delay measured``: each torque acts after its own
measured compute time, so the run is not deterministic) or ``"trace"``; ``delay_trace`` is the
file of compute times [us] of the trace mode (``--delay-trace``; relative to the working
folder, and giving it alone selects the trace mode, as on the CLI); ``compute_scale`` in
(0, 1e6] multiplies the compute times of either real-time mode (``--compute-scale``)."""
TOP_KEYS = {"name", "base", "sweep", "runs"}

GRID_TEMPLATE = """\
# A sweep grid for `python -m bench sweep --grid FILE.toml`.
name = "nu-and-delay"          # used in reports and provenance

[base]                          # values shared by every run
ref = "cubic"                   # cubic | step
tc = 0.005                      # [s], a multiple of 1e-4
plant = "mujoco"                # mujoco | euler

[sweep]                         # the cartesian product of these lists
algo = ["mpc-npln", "mpc-npla"]
dist = ["Cf+Zu", "Cf+P1"]       # Cf | Cf+Zu | Cf+P1 | payload:KG
Nu = [1, 2, 3]
delay = [0, "Tc"]

# delay_source = "trace"       # real-time mode: fixed (default) | measured | trace,
# delay_trace = "times.txt"     #   with the trace's compute times [us] and an optional
# compute_scale = 2.0           #   factor on them (0, 1e6]

# [[runs]]                      # and/or explicit runs, each overriding [base]
# algo = "ctc-pid"
# alpha = [18, 20]
"""


def _check_type(where: str, key: str, value: Any, types: tuple[type, ...]) -> None:
    if isinstance(value, bool) and bool not in types:
        ok = False
    else:
        ok = isinstance(value, types)
    if not ok:
        names = " or ".join(t.__name__ for t in types)
        raise ConfigError(f"{where}: {key} must be {names}, got {type(value).__name__} {value!r}")


def _unused_scenario_keys(given: set[str], dist: str, robot: Robot) -> dict[str, str]:
    """The scenario keys in ``given`` that would not act with disturbance ``dist`` (canonical), with why."""
    parts = set(dist.split("+"))
    out: dict[str, str] = {}
    if "Zu" not in parts:
        for key in ("zu_torque", "zu_joint", "zu_time"):
            if key in given:
                out[key] = f"sets the Zu disturbance, but dist {dist!r} has no Zu"
    payload = any(p.startswith("payload:") for p in parts) or ("P1" in parts and not robot.is_eddm)
    if "payload_distance" in given and not payload:
        out["payload_distance"] = f"places a payload, but dist {dist!r} carries none"
    return out


def spec_from_values(
    values: dict[str, Any],
    where: str = "run",
    droppable: frozenset[str] | set[str] = frozenset(),
    dropped: dict[str, str] | None = None,
) -> RunSpec:
    """Build a RunSpec from flat key/values (scenario keys, 'algo', controller options).

    A key that would not act in this run (a Zu setting without Zu, a QP option of MPC-NPLa...) is
    an error naming why, unless it is in ``droppable`` (a grid's [base] or [sweep] key, which may
    act only in some of the runs it is crossed with): then it is left out of this run and recorded
    in ``dropped`` (key -> why).
    """
    values = dict(values)
    algo = values.pop("algo", None)
    if algo is None:
        raise ConfigError(f"{where}: algo is missing; valid: {', '.join(algorithms())}")
    if algo not in algorithms():
        raise ConfigError(f"{where}: algo: unknown algorithm {algo!r}; valid: {', '.join(algorithms())}")
    scen: dict[str, Any] = {}
    for key, types in SCENARIO_KEYS.items():
        if key in values:
            value = values.pop(key)
            _check_type(where, key, value, types)
            scen[key] = value
    ent = entry(algo)
    ctl_names = set(ent.option_names())
    unknown = sorted(set(values) - ctl_names)
    if unknown:
        valid = sorted(set(SCENARIO_KEYS) | ctl_names | {"algo"})
        raise ConfigError(f"{where}: {unknown[0]}: unknown key for {algo}; valid: {', '.join(valid)}")
    for key, types in ent.extra_options.items():
        if key in values:
            _check_type(where, key, values[key], types)
    options = {k: _tuples(v) for k, v in values.items()}
    Tc = scen.pop("tc", 0.005)
    if isinstance(Tc, bool) or not math.isfinite(_float(Tc)):
        raise ConfigError(f"{where}: tc must be a finite number [s]")
    Tc = _float(Tc)
    try:
        robot = load_robot(scen.pop("robot", "eddm"))
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    kwargs: dict[str, Any] = {"robot": robot.key, "Tc": Tc}

    def drop_or_refuse(unused: dict[str, str], where_from: dict[str, Any]) -> None:
        for key, why in unused.items():
            if key not in droppable:
                raise ConfigError(f"{key}: {why}, so it would not act; leave it out")
            where_from.pop(key)
            if dropped is not None:
                dropped.setdefault(key, why)

    try:
        dist = canonical_disturbance(scen.get("dist", "Cf" if robot.is_eddm else "nominal"), robot.key)
        drop_or_refuse(_unused_scenario_keys(set(scen), dist, robot), scen)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    try:
        kwargs["delay"] = parse_delay(scen.pop("delay", 0), Tc)
        if "levels" in scen:
            lv = scen.pop("levels")
            kwargs["levels"] = parse_levels(lv, robot.n) if isinstance(lv, str) else _levels_from_list(lv)
        if "t_changes" in scen:
            kwargs["t_changes"] = _times(scen.pop("t_changes"))
        if "zu_joint" in scen:
            j = scen.pop("zu_joint")
            if not 1 <= j <= robot.n:
                raise ConfigError(f"zu_joint: must be a joint number in [1, {robot.n}] for {robot.key}, got {j}")
            kwargs["zu_joint"] = j - 1
        for key in ("t_move", "t_end", "zu_torque", "zu_time", "payload_distance", "compute_scale"):
            if key in scen:
                kwargs[key] = _float(scen.pop(key))  # the Scenario checks the range
        if "delay_trace" in scen and "delay_source" not in scen:
            scen["delay_source"] = "trace"  # as --delay-trace on the CLI
        if "dist" not in scen and not robot.is_eddm:
            scen["dist"] = "nominal"
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    except OverflowError:
        raise ConfigError(f"{where}: a number is out of range") from None
    kwargs.update(scen)
    try:
        scenario = Scenario(**kwargs)
        drop_or_refuse(unused_options(algo, RunSpec.make(algo, scenario).context(), options), options)
        spec = RunSpec.make(algo, scenario, **options)
        spec.resolved()
        validate(spec)  # Tc a whole multiple of Tp, as `bench run` checks
        check_per_joint_fields(make_config(algo, spec.controller_options()), robot.n, robot.key)
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return spec


def _float(v: float | int) -> float:
    """``float(v)``, or inf for an integer beyond the float range (TOML integers are unbounded)."""
    try:
        return float(v)
    except OverflowError:
        return math.inf


def _tuples(v: Any) -> Any:
    return tuple(_tuples(a) for a in v) if isinstance(v, list) else v


def _times(value: list) -> tuple[float, ...]:
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ConfigError(f"t_changes: must be a list of numbers [s], got {value!r}")
    return tuple(_float(v) for v in value)


def _levels_from_list(value: list) -> tuple[tuple[float, ...], ...]:
    ok = all(
        isinstance(lv, list) and lv and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in lv)
        for lv in value
    )
    if not ok:
        raise ConfigError(f"levels: must be a list of levels, each a list of numbers [rad], got {value!r}")
    levels = tuple(tuple(_float(v) for v in lv) for lv in value)
    if len(levels) < 2:
        raise ConfigError(f"levels: must hold at least two levels, got {value!r}")
    return levels


def count_runs(sweep: dict[str, list], runs: list) -> int:
    """Number of runs a grid describes: the product of the [sweep] list lengths (if any) plus the [[runs]]."""
    product = math.prod(len(v) for v in sweep.values()) if (sweep or not runs) else 0
    return product + len(runs)


def load_grid(path: str | Path, max_runs: int | None = None) -> tuple[str, list[RunSpec]]:
    """Read a TOML grid file: returns (name, specs). Unknown keys and bad types are errors.

    A grid of more than ``max_runs`` runs (default :data:`MAX_RUNS`) is refused before any spec
    is built, with the count in the message.
    """
    limit = MAX_RUNS if max_runs is None else max_runs
    path = Path(path)
    if not os.path.lexists(path):
        raise ConfigError(f"grid: file {path} not found; pass 'paper' or an existing .toml file")
    text = read_text(path, "grid")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"grid: {path} is not valid TOML: {exc}") from None
    unknown = sorted(set(data) - TOP_KEYS)
    if unknown:
        raise ConfigError(
            f"grid: {unknown[0]}: unknown top-level key in {path}; valid: {', '.join(sorted(TOP_KEYS))}"
        )
    name = data.get("name", path.stem)
    _check_type("grid", "name", name, (str,))
    check_output_name("grid: name", name, "results/NAME")
    base = data.get("base", {})
    sweep = data.get("sweep", {})
    runs = data.get("runs", [])
    _check_type("grid", "base", base, (dict,))
    _check_type("grid", "sweep", sweep, (dict,))
    _check_type("grid", "runs", runs, (list,))
    for key, values in sweep.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"grid: sweep.{key} must be a non-empty list, got {values!r}")
    total = count_runs(sweep, runs)
    if total > limit:
        sizes = " x ".join(f"{len(v)} {k}" for k, v in sweep.items()) or "no [sweep]"
        raise ConfigError(
            f"grid: {path} describes {total:,} runs ({sizes}, plus {len(runs)} [[runs]]), more than the "
            f"limit of {limit:,}; split the grid or raise the limit with --max-runs {total}"
        )
    specs: list[RunSpec] = []
    dropped: dict[str, str] = {}  # keys of [base] or [sweep] left out of some run, with why
    acted: set[str] = set()  # keys that acted in some run

    def add(values: dict[str, Any], where: str, droppable: set[str]) -> None:
        left_out: dict[str, str] = {}
        specs.append(spec_from_values(values, where, droppable, left_out))
        acted.update(set(values) - set(left_out))
        for key, why in left_out.items():
            dropped.setdefault(key, why)

    if sweep or not runs:
        keys = list(sweep)
        for combo in itertools.product(*(sweep[k] for k in keys)):
            values = {**base, **dict(zip(keys, combo, strict=True))}
            where = (
                "grid " + ", ".join(f"{k}={v}" for k, v in zip(keys, combo, strict=True))
                if keys
                else "grid base"
            )
            add(values, where, set(values))
    for i, run in enumerate(runs):
        _check_type("grid", f"runs[{i}]", run, (dict,))
        add({**base, **run}, f"grid runs[{i}]", set(base) - set(run))
    if not specs:
        raise ConfigError(f"grid: {path} defines no runs; add a [sweep] or [[runs]] table")
    never = [k for k in dropped if k not in acted]
    if never:
        key = never[0]
        raise ConfigError(
            f"grid: {key}: acts in no run of the grid ({dropped[key]}); leave it out"
        )
    return name, specs


def resolve_grid(grid: str, max_runs: int | None = None) -> tuple[str, list[RunSpec]]:
    """'paper' (MuJoCo plant) or 'paper-euler' (the paper's Euler plant): the paper grid; else a TOML file.

    ``max_runs``: the grid-size limit of :func:`load_grid` (default :data:`MAX_RUNS`).
    """
    if grid in PAPER_PLANTS:
        return grid, paper_grid(PAPER_PLANTS[grid])
    return load_grid(grid, max_runs)
