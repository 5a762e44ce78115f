"""Name -> controller entry registry: the one place that knows every algorithm, the paper's and users'.

An :class:`Entry` holds a factory, its config class, the per-scenario defaults and capability
tags, so the harness never branches on an algorithm's name. The paper's five controllers are
built in; others come from :func:`register` (in-process), or from the entry-point group
``eddm_bench.controllers`` (each entry point names a callable returning an :class:`Entry` or a
list of them, or a module that calls :func:`register` on import), which sweep worker processes
load too.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

import numpy as np

from controllers.base import Controller
from models.errors import ConfigError
from models.robot import RobotModel

ENTRY_POINT_GROUP = "eddm_bench.controllers"
"""The entry-point group of users' controllers."""

ALGORITHMS = ("mpc-no", "mpc-npln", "mpc-npla", "ctc-pid", "ctc-pid2dof")
"""The paper's algorithms."""

PREDICTIVE = "predictive"
"""Capability: needs the reference over a horizon (``controller.horizon`` > 0)."""
DELAY_MODEL = "delay_model"
"""Capability: models a computational delay of d samples itself (option ``delay``)."""
INTERNAL_REFERENCE = "internal_reference"
"""Capability: has an internal reference trajectory for steps (option ``t_ref``)."""


@dataclass(frozen=True)
class Context:
    """What per-scenario defaults may depend on."""

    Tc: float
    """Sampling period [s]."""
    ref: str
    """Reference shape, 'cubic' or 'step'."""
    delay: int
    """Computational delay of the loop [samples]."""
    robot: RobotModel
    """The controller's model of the arm."""
    robot_key: str = "eddm"
    """The robot's name as given to --robot."""
    q0: tuple[float, ...] | None = None
    """The configuration the run starts from [rad] (n,), e.g. for tuning from M(q0)."""
    reference: tuple[np.ndarray, np.ndarray, np.ndarray] | None = field(default=None, compare=False, repr=False)
    """The run's reference at the samples k Tc, k = 0..n_samples: ``(q, qd, qdd)``, each (n_samples + 1, n)
    [rad, rad/s, rad/s^2], e.g. for tuning to the torque it asks for; None when not known."""


DefaultsFn = Callable[[Context, dict[str, Any]], dict[str, Any]]
UnusedFn = Callable[[Context, dict[str, Any]], dict[str, str]]
"""``unused(context, options) -> {name: why}``: the given options that would not act in this run."""


def _no_defaults(ctx: Context, options: dict[str, Any]) -> dict[str, Any]:
    return dict(options)


def _none_unused(ctx: Context, options: dict[str, Any]) -> dict[str, str]:
    return {}


@dataclass(frozen=True)
class Entry:
    """A registered controller."""

    name: str
    """The name used by --algo and in results."""
    factory: Callable[..., Controller]
    """``factory(config, Tc, robot) -> Controller`` with robot a :class:`models.robot.RobotModel`."""
    config_cls: type
    """Frozen dataclass of the controller's options."""
    defaults: DefaultsFn = _no_defaults
    """``defaults(context, options) -> options``: fills per-scenario defaults (never overrides a given
    option) and consumes the entry's ``extra_options``."""
    capabilities: frozenset[str] = frozenset()
    """Tags such as PREDICTIVE, DELAY_MODEL, INTERNAL_REFERENCE, 'paper', 'peer'."""
    extra_options: dict[str, tuple[type, ...]] = field(default_factory=dict)
    """Options the defaults consume that are not config fields, with their types (e.g. delay_aware)."""
    description: str = ""
    """One line for --help and reports."""
    unused: UnusedFn = _none_unused
    """``unused(context, options) -> {name: why}``: options given that this controller would not use in
    this run (e.g. a QP solver for a controller without a QP); giving one is an error, so that no
    option is accepted and silently ignored."""

    def option_names(self) -> tuple[str, ...]:
        """Config fields and extra options."""
        return tuple(f.name for f in dataclasses.fields(self.config_cls)) + tuple(self.extra_options)


_ENTRIES: dict[str, Entry] = {}
_PLUGINS_LOADED = False


def _add(entry: Entry, replace: bool = False) -> None:
    if not isinstance(entry, Entry):
        raise ConfigError(f"entry: must be a controllers.registry.Entry, got {type(entry).__name__}")
    if not dataclasses.is_dataclass(entry.config_cls):
        raise ConfigError(f"config_cls: must be a dataclass of the controller's options, got {entry.config_cls!r}")
    if entry.name in _ENTRIES and not replace and _ENTRIES[entry.name] is not entry:
        raise ConfigError(f"algo: {entry.name!r} is already registered; choose another name")
    _ENTRIES[entry.name] = entry


def register(
    name: str | Entry,
    controller_cls: Callable[..., Controller] | None = None,
    config_cls: type | None = None,
    *,
    defaults: DefaultsFn = _no_defaults,
    capabilities: frozenset[str] | set[str] = frozenset(),
    description: str = "",
    replace: bool = False,
) -> Entry:
    """Add a controller of your own, to run it in any scenario, sweep or CLI command.

    Either ``register(Entry(...))`` or ``register(name, controller_cls, config_cls, ...)``.
    ``controller_cls(config, Tc, robot)`` must follow :class:`controllers.base.Controller`
    (``horizon``, ``reset``, ``step``); ``robot`` is the controller's
    :class:`models.robot.RobotModel` (its ``n`` joints, ``u_max``, ``mass_matrix``...).
    Registering the same name twice is an error unless ``replace``. For sweep workers (spawned
    processes) to see it, expose it through the ``eddm_bench.controllers`` entry-point group.
    """
    _load_plugins()
    if isinstance(name, Entry):
        entry = name
    else:
        if name in ALGORITHMS:
            raise ConfigError(f"algo: {name!r} is one of the paper's algorithms; choose another name")
        if controller_cls is None or config_cls is None:
            raise ConfigError("register: give an Entry, or a name with controller_cls and config_cls")
        entry = Entry(
            name, controller_cls, config_cls, defaults, frozenset(capabilities), description=description
        )
    _add(entry, replace=replace)
    return entry


def unregister(name: str) -> None:
    """Remove a user's controller (the paper's cannot be removed)."""
    if name in ALGORITHMS:
        raise ConfigError(f"algo: {name!r} is one of the paper's algorithms and cannot be removed")
    _ENTRIES.pop(name, None)


def _load_plugins() -> None:
    """Import the paper's entries, then every entry point of the group (once per process)."""
    global _PLUGINS_LOADED
    if _PLUGINS_LOADED:
        return
    _PLUGINS_LOADED = True
    from controllers import paper_entries

    for entry in paper_entries.entries():
        _add(entry)
    try:
        from controllers import peers
    except ImportError:  # the peers package is optional
        peers = None
    for entry in getattr(peers, "entries", list)():
        _add(entry)
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            obj = ep.load()
        except Exception as exc:  # a broken plugin is named, never silently skipped
            raise ConfigError(
                f"algo: the entry point {ep.name!r} ({ep.value}) of {ENTRY_POINT_GROUP} failed to load: "
                f"{type(exc).__name__}: {exc}"
            ) from None
        if callable(obj) and not isinstance(obj, type):
            got = obj()
            for entry in got if isinstance(got, (list, tuple)) else [got]:
                if entry is not None:
                    _add(entry, replace=True)


def entries() -> dict[str, Entry]:
    """Every registered entry by name (the paper's first)."""
    _load_plugins()
    return dict(_ENTRIES)


def algorithms() -> tuple[str, ...]:
    """The registered controller names, the paper's first."""
    return tuple(entries())


def find_name(algo: str) -> str | None:
    """The registered name of ``algo``, matched regardless of case ('MPC-NPLn' is 'mpc-npln'), or None."""
    if not isinstance(algo, str):
        return None
    known = entries()
    if algo in known:
        return algo
    folded = {name.casefold(): name for name in known}
    return folded.get(algo.strip().casefold())


def canonical_name(algo: str) -> str:
    """:func:`find_name`, or a ConfigError listing the valid names with the nearest one ("did you mean")."""
    found = find_name(algo)
    if found is not None:
        return found
    names = algorithms()
    hint = ""
    if isinstance(algo, str):
        folded = {name.casefold(): name for name in names}
        close = difflib.get_close_matches(algo.strip().casefold(), list(folded), n=1, cutoff=0.6)
        hint = f" (did you mean {folded[close[0]]!r}?)" if close else ""
    raise ConfigError(f"algo: unknown algorithm {algo!r}{hint}; valid: {', '.join(names)}")


def entry(algo: str) -> Entry:
    """The entry of an algorithm (any case), or a ConfigError listing the valid names."""
    return entries()[canonical_name(algo)]


def config_class(algo: str) -> type:
    """The frozen config dataclass of an algorithm."""
    return entry(algo).config_cls


def option_names(algo: str) -> tuple[str, ...]:
    """The option names the algorithm accepts (config fields and the entry's extra options)."""
    return entry(algo).option_names()


def unused_options(algo: str, ctx: Context, options: dict[str, Any]) -> dict[str, str]:
    """The given ``options`` that ``algo`` would not use in a run of ``ctx``, each with the reason."""
    return dict(entry(algo).unused(ctx, dict(options)))


def resolve_options(algo: str, ctx: Context, options: dict[str, Any]) -> dict[str, Any]:
    """Options with the entry's per-scenario defaults filled in.

    Unknown keys are an error, and so is an option that would not act in this run (the entry's
    :attr:`Entry.unused`), naming why.
    """
    ent = entry(algo)
    names = set(ent.option_names())
    unknown = sorted(set(options) - names)
    if unknown:
        raise ConfigError(f"{unknown[0]}: not an option of {algo}; valid: {', '.join(sorted(names))}")
    unused = ent.unused(ctx, dict(options))
    if unused:
        name, why = next(iter(unused.items()))
        raise ConfigError(f"{name}: {why}, so it would not act; leave it out")
    return ent.defaults(ctx, dict(options))


def make_config(algo: str, options: dict[str, Any]) -> Any:
    """Build and validate an algorithm's config from resolved options (unknown keys are an error)."""
    cfg_cls = config_class(algo)
    names = {f.name for f in dataclasses.fields(cfg_cls)}
    unknown = sorted(set(options) - names)
    if unknown:
        raise ConfigError(f"{unknown[0]}: not an option of {algo}; valid: {', '.join(sorted(names))}")
    try:
        return cfg_cls(**options)
    except TypeError as exc:
        raise ConfigError(f"{algo}: {exc}") from None


def make_controller(algo: str, Tc: float, options: dict[str, Any] | None, robot: RobotModel) -> Controller:
    """Instantiate a registered controller with resolved options, sampling period and model."""
    if not (isinstance(Tc, (int, float)) and math.isfinite(Tc) and Tc > 0):
        raise ConfigError(f"Tc: must be a finite number > 0 [s], got {Tc!r}")
    return entry(algo).factory(make_config(algo, options or {}), Tc, robot)
