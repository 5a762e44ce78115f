"""Grids of runs: the paper's, or one described in a TOML file (any parameter can be swept)."""

from __future__ import annotations

import itertools
import math
import tomllib
from pathlib import Path
from typing import Any

from bench.paper import PAPER_PLANTS, paper_grid
from bench.runner import RunSpec
from bench.scenarios import Scenario, parse_delay, parse_levels
from controllers.registry import MPC_ALGORITHMS, algorithms, option_names
from models.errors import ConfigError

SCENARIO_KEYS: dict[str, tuple[type, ...]] = {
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
    "payload_distance": (float, int),
}
"""Scenario keys a grid may set, with their TOML types."""
EXTRA_CONTROLLER_KEYS = {"delay_aware": (bool,)}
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
    ctl_names = set(option_names(algo)) | (set(EXTRA_CONTROLLER_KEYS) if algo in MPC_ALGORITHMS else set())
    unknown = sorted(set(values) - ctl_names)
    if unknown:
        valid = sorted(set(SCENARIO_KEYS) | ctl_names | {"algo"})
        raise ConfigError(f"{where}: {unknown[0]}: unknown key for {algo}; valid: {', '.join(valid)}")
    options = {k: (tuple(v) if isinstance(v, list) else v) for k, v in values.items()}
    Tc = float(scen.pop("tc", 0.005))
    if not math.isfinite(Tc):
        raise ConfigError(f"{where}: tc must be a finite number [s]")
    kwargs: dict[str, Any] = {"Tc": Tc, "delay": parse_delay(scen.pop("delay", 0), Tc)}
    if "levels" in scen:
        lv = scen.pop("levels")
        kwargs["levels"] = parse_levels(lv) if isinstance(lv, str) else _levels_from_list(lv, where)
    if "t_changes" in scen:
        kwargs["t_changes"] = tuple(float(v) for v in scen.pop("t_changes"))
    for key in ("t_move", "t_end", "zu_torque", "zu_time", "payload_distance"):
        if key in scen:
            kwargs[key] = float(scen.pop(key))
    kwargs.update(scen)
    try:
        spec = RunSpec.make(algo, Scenario(**kwargs), **options)
        spec.resolved()
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return spec


def _levels_from_list(value: list, where: str) -> tuple[tuple[float, float], ...]:
    try:
        levels = tuple((float(a), float(b)) for a, b in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: levels must be a list of [q1, q2] pairs [rad], got {value!r}") from None
    if len(levels) < 2:
        raise ConfigError(f"{where}: levels must hold at least two [q1, q2] pairs, got {value!r}")
    return levels


def load_grid(path: str | Path) -> tuple[str, list[RunSpec]]:
    """Read a TOML grid file: returns (name, specs). Unknown keys and bad types are errors."""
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


def resolve_grid(grid: str) -> tuple[str, list[RunSpec]]:
    """'paper' (MuJoCo plant) or 'paper-euler' (the paper's Euler plant): the paper grid; else a TOML file."""
    if grid in PAPER_PLANTS:
        return grid, paper_grid(PAPER_PLANTS[grid])
    return load_grid(grid)
