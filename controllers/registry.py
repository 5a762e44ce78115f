"""Name -> controller class registry, the one place that knows every algorithm."""

from __future__ import annotations

import dataclasses
from typing import Any

from controllers.base import Controller
from models.errors import ConfigError
from models.params import NOMINAL, LumpedParams

ALGORITHMS = ("mpc-no", "mpc-npln", "mpc-npla", "ctc-pid", "ctc-pid2dof")
"""The paper's algorithms."""
MPC_ALGORITHMS = ("mpc-no", "mpc-npln", "mpc-npla")
_USER: dict[str, tuple[type, type]] = {}


def register(name: str, controller_cls: type, config_cls: type) -> None:
    """Add a controller of your own under ``name``, to run it in any scenario or sweep.

    ``controller_cls(config, Tc, params)`` must follow :class:`controllers.base.Controller`
    (``horizon``, ``reset``, ``step``) and ``config_cls`` must be a dataclass of its options.
    Register at import time of your module so that sweep worker processes see it too.
    """
    if name in ALGORITHMS:
        raise ConfigError(f"algo: {name!r} is one of the paper's algorithms; choose another name")
    if not dataclasses.is_dataclass(config_cls):
        raise ConfigError(f"config_cls: must be a dataclass of the controller's options, got {config_cls!r}")
    _USER[name] = (controller_cls, config_cls)


def algorithms() -> tuple[str, ...]:
    """The paper's algorithms followed by the registered ones."""
    return ALGORITHMS + tuple(_USER)


def _classes(algo: str) -> tuple[type, type]:
    if algo in _USER:
        return _USER[algo]
    if algo in MPC_ALGORITHMS:
        from controllers import mpc

        cls = {"mpc-no": mpc.MpcNO, "mpc-npln": mpc.MpcNPLn, "mpc-npla": mpc.MpcNPLa}[algo]
        return cls, mpc.MpcConfig
    if algo == "ctc-pid":
        from controllers import ctc

        return ctc.CtcPid, ctc.CtcPidConfig
    if algo == "ctc-pid2dof":
        from controllers import ctc

        return ctc.CtcPid2dof, ctc.CtcPid2dofConfig
    raise ConfigError(f"algo: unknown algorithm {algo!r}; valid: {', '.join(algorithms())}")


def config_class(algo: str) -> type:
    """The frozen config dataclass of an algorithm."""
    return _classes(algo)[1]


def option_names(algo: str) -> tuple[str, ...]:
    """The option names the algorithm's config accepts."""
    return tuple(f.name for f in dataclasses.fields(config_class(algo)))


def make_config(algo: str, options: dict[str, Any]) -> Any:
    """Build and validate an algorithm's config from options (unknown keys are an error)."""
    cfg_cls = config_class(algo)
    names = set(option_names(algo))
    unknown = sorted(set(options) - names)
    if unknown:
        raise ConfigError(f"{unknown[0]}: not an option of {algo}; valid: {', '.join(sorted(names))}")
    return cfg_cls(**options)


def make_controller(
    algo: str, Tc: float, options: dict[str, Any] | None = None, params: LumpedParams = NOMINAL
) -> Controller:
    """Instantiate a registered controller with the given options, sampling period and model."""
    cls, _ = _classes(algo)
    return cls(make_config(algo, options or {}), Tc, params)
