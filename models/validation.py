"""The one validation module: ranges, flags and per-joint vectors, each failure a ConfigError naming the field.

Every config dataclass (controllers, scenarios, grids) checks its fields with these helpers, so
that a bad value always reads ``FIELD: must be ..., got VALUE`` with the valid range.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from models.errors import ConfigError


def check_flag(field: str, value: Any) -> bool:
    """``value`` must be exactly True or False (no strings, no numbers)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ConfigError(f"{field}: must be true or false, got {value!r}")
    return bool(value)


def check_int(field: str, value: Any, lo: int, hi: int | None = None, what: str = "") -> int:
    """An integer in ``[lo, hi]`` (``hi`` None: no upper bound)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{field}: must be an integer{what}, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ConfigError(f"{field}: must be {rng}{what}, got {value!r}")
    return int(value)


def check_float(
    field: str,
    value: Any,
    lo: float = -math.inf,
    hi: float = math.inf,
    lo_open: bool = False,
    hi_open: bool = False,
    unit: str = "",
) -> float:
    """A finite number in the interval given by ``lo``, ``hi`` and whether each end is open."""
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        v = math.nan
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if isinstance(value, (bool, np.bool_, str)) or not ok:
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        raise ConfigError(f"{field}: must be a finite number in {rng}{unit}, got {value!r}")
    return v


def joint_values(
    value: Any, field: str, positive: bool = True, allow_zero: bool = False, unit: str = ""
) -> tuple[float, ...]:
    """A per-joint value: a number (every joint) or a sequence of numbers (one per joint), checked finite.

    Returns a tuple of floats (length 1 for a number); :func:`per_joint` broadcasts it to n joints.
    ``positive``: each value > 0 (or >= 0 with ``allow_zero``).
    """
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_)):
        values: Sequence[Any] = (value,)
    elif isinstance(value, (list, tuple, np.ndarray)):
        values = list(value)
    else:
        raise ConfigError(f"{field}: must be a number or a list of numbers (one per joint){unit}, got {value!r}")
    out = []
    for v in values:
        if isinstance(v, (bool, np.bool_, str)) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ConfigError(f"{field}: must be a number or a list of numbers (one per joint){unit}, got {value!r}")
        try:
            f = float(v)
        except OverflowError:  # an integer beyond the float range (TOML allows any)
            f = math.inf
        bad = not math.isfinite(f) or (positive and (f < 0 if allow_zero else f <= 0))
        if bad:
            rng = "finite and >= 0" if (positive and allow_zero) else "finite and > 0" if positive else "finite"
            raise ConfigError(f"{field}: each value must be {rng}{unit}, got {value!r}")
        out.append(f)
    if not out:
        raise ConfigError(f"{field}: must hold at least one number, got {value!r}")
    return tuple(out)


def per_joint(values: Sequence[float] | None, n: int, field: str) -> tuple[float, ...] | None:
    """Broadcast a per-joint tuple (length 1 or n) to n joints, or a ConfigError naming the field."""
    if values is None:
        return None
    if len(values) == 1:
        return tuple(values) * n
    if len(values) != n:
        raise ConfigError(f"{field}: needs 1 or {n} values (one per joint of this arm), got {len(values)}")
    return tuple(values)


PER_JOINT_ANNOTATION = "tuple[float, ...]"
"""Config fields annotated with this type (optionally ``| None``) hold per-joint values."""


def check_per_joint_fields(config: Any, n: int, robot: str = "this arm") -> None:
    """Check every per-joint field of a config dataclass against the arm's ``n`` joints.

    A field is per-joint when its annotation is ``tuple[float, ...]`` (or that ``| None``), as
    every per-joint field of this project's configs is; each must hold 1 or ``n`` values. This
    is what building the controller would check, done before anything runs.
    """
    import dataclasses

    if not dataclasses.is_dataclass(config):
        return
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if PER_JOINT_ANNOTATION in str(f.type) and isinstance(value, tuple):
            if len(value) not in (1, n):
                raise ConfigError(
                    f"{f.name}: needs 1 or {n} values (one per joint of {robot}), got {len(value)}: {value!r}"
                )


def check_output_name(field: str, name: Any, where: str = "NAME") -> str:
    """A name that becomes one output folder (``where``): non-empty, no path separator, not ``.`` or ``..``.

    A grid or study named ``../../x``, ``/tmp/x`` or ``""`` would write outside ``results/`` or
    straight into it; such a name is a ConfigError naming ``field``.
    """
    import os

    seps = {"/", "\\", os.sep} | ({os.altsep} if os.altsep else set())
    bad = (
        not isinstance(name, str)
        or not name.strip()
        or name.strip() in (".", "..")
        or any(sep in name for sep in seps)
        or "\0" in name
    )
    if bad:
        raise ConfigError(
            f"{field}: must be a plain folder name for {where} (not empty, no '/' or '\\', not '.' or "
            f"'..'), got {name!r}"
        )
    return name


def all_finite(a: np.ndarray) -> bool:
    """Whether every entry of the small float array ``a`` is finite.

    The same answer as ``np.isfinite(a).all()``, several times faster for the few entries of a
    joint vector (numpy's reductions cost about a microsecond each, called every sample).
    """
    return all(map(math.isfinite, a.ravel().tolist()))
