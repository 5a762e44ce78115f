"""Grids of runs: the paper's, or one described in a TOML file (any parameter can be swept)."""

from __future__ import annotations

import itertools
import math
import tomllib
from pathlib import Path
from typing import Any

from bench.paper import PAPER_PLANTS, paper_grid
from bench.runner import RunSpec, validate
from bench.scenarios import Scenario, parse_delay, parse_levels
from controllers.registry import algorithms, entry, make_config
from models.errors import ConfigError
from models.robots import load_robot
from models.validation import check_per_joint_fields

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


def spec_from_values(values: dict[str, Any], where: str = "run") -> RunSpec:
    """Build a RunSpec from flat key/values (scenario keys, 'algo', controller options)."""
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
        spec = RunSpec.make(algo, Scenario(**kwargs), **options)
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
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"grid: file {path} not found; pass 'paper' or an existing .toml file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"grid: cannot read {path}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"grid: {path} is not valid TOML: {exc}") from None
    unknown = sorted(set(data) - TOP_KEYS)
    if unknown:
        raise ConfigError(
            f"grid: {unknown[0]}: unknown top-level key in {path}; valid: {', '.join(sorted(TOP_KEYS))}"
        )
    name = data.get("name", path.stem)
    _check_type("grid", "name", name, (str,))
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
    if sweep or not runs:
        keys = list(sweep)
        for combo in itertools.product(*(sweep[k] for k in keys)):
            values = {**base, **dict(zip(keys, combo, strict=True))}
            where = (
                "grid " + ", ".join(f"{k}={v}" for k, v in zip(keys, combo, strict=True))
                if keys
                else "grid base"
            )
            specs.append(spec_from_values(values, where))
    for i, run in enumerate(runs):
        _check_type("grid", f"runs[{i}]", run, (dict,))
        specs.append(spec_from_values({**base, **run}, f"grid runs[{i}]"))
    if not specs:
        raise ConfigError(f"grid: {path} defines no runs; add a [sweep] or [[runs]] table")
    return name, specs


def resolve_grid(grid: str, max_runs: int | None = None) -> tuple[str, list[RunSpec]]:
    """'paper' (MuJoCo plant) or 'paper-euler' (the paper's Euler plant): the paper grid; else a TOML file.

    ``max_runs``: the grid-size limit of :func:`load_grid` (default :data:`MAX_RUNS`).
    """
    if grid in PAPER_PLANTS:
        return grid, paper_grid(PAPER_PLANTS[grid])
    return load_grid(grid, max_runs)
