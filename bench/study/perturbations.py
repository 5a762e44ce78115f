"""Perturbation models of a robustness study: distributions, the eight kinds, and seeded samples.

A study perturbs the *plant* only; the controllers keep the nominal model. Each kind has
parameters, each given in the study file as a number (fixed) or a distribution (uniform,
normal or log-normal, with bounds). Drawn per sample:

============  ===================================================================================
kind          parameters (unit; per joint/body values are drawn independently)
============  ===================================================================================
model         EDDM: factors ``p1`` .. ``p5`` on the lumped parameters; MJCF arms: factors
              ``mass``, ``com`` (centre-of-mass position in the body frame), ``inertia`` per
              moving body; ``scale`` is the distribution of every factor not given itself
friction      factors ``viscous`` and ``coulomb`` on each joint's friction, ``coulomb_add``
              (Coulomb friction added, fraction of the joint's torque limit u_max)
payload       ``mass`` [kg] and ``distance`` [m] (EDDM: from joint 2 along link 2; arms: along
              the last body's z axis) of a point mass
measurement   Gaussian noise ``q_sigma`` [rad] and ``qd_sigma`` [rad/s] on the measured state,
              and ``filter_tau`` [s], a first-order filter on the measured velocity (0 = none)
torque_noise  Gaussian noise ``sigma`` (fraction of u_max) on the torque reaching the joints,
              drawn once per control sample
lag           first-order actuator response, time constant ``tau`` [s]
delay         extra input delay ``delay`` [s] plus ``jitter`` [s] (uniform in [0, jitter] per
              sample), resolved to whole plant substeps; torques are applied in order
pulses        ``count`` external torque pulses (rounded to a whole number) of ``amplitude``
              (fraction of u_max, random sign) lasting ``duration`` [s], each on a random joint
              at a random time in the run
============  ===================================================================================

Each perturbation of a sample has its own random stream,
``numpy.random.default_rng([seed, index, crc32("CLASS.KIND"), part])`` (part 0 draws the
parameters, part 1 the noise and pulse times during the run), so a sample depends only on the
study seed, its index and the perturbation's name, never on the worker or the order of runs.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from models.errors import ConfigError

DISTRIBUTIONS = ("uniform", "normal", "lognormal")
"""Distribution names of the study file ('log-normal' is accepted for 'lognormal')."""
TAIL = 3.090232306167813
"""The 99.9 % quantile of the standard normal: the half-width of an unbounded distribution's span."""
MAX_REJECTIONS = 10_000
"""A bounded normal or log-normal draw is redrawn at most this many times."""
MIN_MASS_IN_BOUNDS = 0.01
"""A bounded normal or log-normal must put at least this much probability inside its bounds."""


@dataclass(frozen=True)
class Param:
    """One parameter of a perturbation kind."""

    name: str
    nominal: float
    """The unperturbed value (1 for a factor, 0 for an added quantity)."""
    lo: float
    """Smallest valid value."""
    lo_open: bool
    """True when ``lo`` itself is not valid."""
    unit: str
    """Unit for messages, e.g. ' [s]' or ' (factor)'."""
    per: str = "one"
    """'one' value, one per 'joint', or one per moving 'body'."""
    robots: str = "all"
    """Where it applies: 'all', 'eddm' or 'arm'."""
    hi: float = math.inf
    """Largest valid value."""


_FACTOR = " (factor)"
_FRACTION = " (fraction of u_max)"
KINDS: dict[str, tuple[Param, ...]] = {
    "model": (
        Param("scale", 1.0, 0.0, True, _FACTOR, per="any"),
        *(Param(f"p{i}", 1.0, 0.0, True, _FACTOR, robots="eddm") for i in range(1, 6)),
        Param("mass", 1.0, 0.0, True, _FACTOR, per="body", robots="arm"),
        Param("com", 1.0, -10.0, False, _FACTOR, per="body", robots="arm", hi=10.0),
        Param("inertia", 1.0, 0.0, True, _FACTOR, per="body", robots="arm"),
    ),
    "friction": (
        Param("viscous", 1.0, 0.0, False, _FACTOR, per="joint"),
        Param("coulomb", 1.0, 0.0, False, _FACTOR, per="joint"),
        Param("coulomb_add", 0.0, 0.0, False, _FRACTION, per="joint", hi=10.0),
    ),
    "payload": (
        Param("mass", 0.0, 0.0, False, " [kg]", hi=1000.0),
        Param("distance", math.nan, 0.0, True, " [m]", hi=10.0),
    ),
    "measurement": (
        Param("q_sigma", 0.0, 0.0, False, " [rad]", hi=1.0),
        Param("qd_sigma", 0.0, 0.0, False, " [rad/s]", hi=100.0),
        Param("filter_tau", 0.0, 0.0, False, " [s]", hi=10.0),
    ),
    "torque_noise": (Param("sigma", 0.0, 0.0, False, _FRACTION, hi=10.0),),
    "lag": (Param("tau", 0.0, 0.0, False, " [s]", hi=10.0),),
    "delay": (
        Param("delay", 0.0, 0.0, False, " [s]", hi=10.0),
        Param("jitter", 0.0, 0.0, False, " [s]", hi=10.0),
    ),
    "pulses": (
        Param("count", 0.0, 0.0, False, " (pulses)", hi=1000.0),
        Param("amplitude", 0.0, 0.0, False, _FRACTION, hi=100.0),
        Param("duration", 0.02, 0.0, True, " [s]", hi=100.0),
    ),
}
"""Every perturbation kind and its parameters, in the order they are drawn and stored."""
PLANT_KINDS = ("model", "friction", "payload")
"""Kinds that change the plant's model (built through MjSpec); the others wrap the plant."""
NOMINAL_CLASS = "nominal"
"""The class of each controller's unperturbed reference run (sample index 0)."""
COMBINED_CLASS = "combined"
"""The class that draws every perturbation of the study at once."""


@dataclass(frozen=True)
class Distribution:
    """A number, or a uniform, normal or log-normal distribution with optional bounds."""

    kind: str
    """'fixed', 'uniform', 'normal' or 'lognormal'."""
    a: float
    """The value (fixed), min (uniform), mean (normal) or median (lognormal)."""
    b: float = 0.0
    """max (uniform), std (normal) or sigma of log (lognormal)."""
    lo: float = -math.inf
    """Lower bound (normal, lognormal: redrawn below it)."""
    hi: float = math.inf
    """Upper bound."""

    def draw(self, rng: np.random.Generator, size: int | None = None) -> np.ndarray:
        """``size`` draws (one if None), as an array."""
        n = 1 if size is None else size
        if self.kind == "fixed":
            return np.full(n, self.a)
        if self.kind == "uniform":
            return rng.uniform(self.a, self.b, n)
        out = np.empty(n)
        for i in range(n):
            for _ in range(MAX_REJECTIONS):
                z = (
                    rng.normal(self.a, self.b)
                    if self.kind == "normal"
                    else self.a * math.exp(rng.normal(0.0, self.b))
                )
                if self.lo <= z <= self.hi:
                    break
            out[i] = min(max(z, self.lo), self.hi)  # reached with probability < 1e-40
        return out

    def support(self) -> tuple[float, float]:
        """(smallest, largest) value a draw can take."""
        if self.kind == "fixed":
            return self.a, self.a
        if self.kind == "uniform":
            return self.a, self.b
        if self.kind == "normal":
            return self.lo, self.hi
        return max(self.lo, 0.0), self.hi

    def span(self, nominal: float) -> float:
        """The largest deviation from ``nominal`` a draw reaches (an unbounded tail: its 99.9 % quantile)."""
        if self.kind == "fixed" or not math.isfinite(nominal):
            return 0.0
        lo, hi = self.support()
        if self.kind == "normal":
            lo, hi = max(lo, self.a - TAIL * self.b), min(hi, self.a + TAIL * self.b)
        elif self.kind == "lognormal":
            lo, hi = max(lo, self.a * math.exp(-TAIL * self.b)), min(hi, self.a * math.exp(TAIL * self.b))
        return max(abs(lo - nominal), abs(hi - nominal))


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{where}: must be a finite number, got {value!r}")
    return float(value)


_DIST_KEYS = {
    "uniform": ({"min", "max"}, set()),
    "normal": ({"mean", "std"}, {"min", "max"}),
    "lognormal": ({"median", "sigma"}, {"min", "max"}),
}


def parse_distribution(where: str, value: Any, param: Param) -> Distribution:
    """A number or an inline table ``{dist = ..., ...}`` checked against the parameter's valid range."""
    rng = f"{'(' if param.lo_open else '['}{param.lo:g}, {param.hi:g}]{param.unit}"

    def check_in_range(v: float, what: str) -> None:
        if (v <= param.lo if param.lo_open else v < param.lo) or v > param.hi:
            raise ConfigError(f"{where}: {what} {v:g} is outside the valid range {rng}")

    if not isinstance(value, Mapping):
        v = _number(where, value)
        check_in_range(v, "value")
        return Distribution("fixed", v)
    kind = value.get("dist")
    kind = "lognormal" if kind == "log-normal" else kind
    if kind not in _DIST_KEYS:
        raise ConfigError(
            f"{where}.dist: must be one of {', '.join(DISTRIBUTIONS)}, got {value.get('dist')!r}"
        )
    required, optional = _DIST_KEYS[kind]
    keys = set(value) - {"dist"}
    missing = sorted(required - keys)
    if missing:
        raise ConfigError(
            f"{where}: a {kind} distribution needs {', '.join(sorted(required))}; {missing[0]} is missing"
        )
    unknown = sorted(keys - required - optional)
    if unknown:
        valid = ", ".join(["dist", *sorted(required | optional)])
        raise ConfigError(f"{where}.{unknown[0]}: unknown key of a {kind} distribution; valid: {valid}")
    nums = {k: _number(f"{where}.{k}", value[k]) for k in keys}
    if kind == "uniform":
        lo, hi = nums["min"], nums["max"]
        if not lo <= hi:
            raise ConfigError(f"{where}: min {lo:g} must be <= max {hi:g}")
        check_in_range(lo, "min")
        check_in_range(hi, "max")
        return Distribution("uniform", lo, hi, lo, hi)
    a = nums["mean"] if kind == "normal" else nums["median"]
    b = nums["std"] if kind == "normal" else nums["sigma"]
    if not b >= 0.0:
        raise ConfigError(f"{where}.{'std' if kind == 'normal' else 'sigma'}: must be >= 0, got {b:g}")
    if kind == "lognormal" and not a > 0.0:
        raise ConfigError(f"{where}.median: must be > 0, got {a:g}")
    lo, hi = nums.get("min", -math.inf), nums.get("max", math.inf)
    if not lo < hi:
        raise ConfigError(f"{where}: min {lo:g} must be < max {hi:g}")
    if math.isfinite(lo):
        check_in_range(lo, "min")
    elif (kind == "normal" and math.isfinite(param.lo)) or (kind == "lognormal" and param.lo > 0.0):
        raise ConfigError(f"{where}: a {kind} distribution of this parameter needs min (valid range {rng})")
    if math.isfinite(hi):
        check_in_range(hi, "max")
    elif math.isfinite(param.hi):
        raise ConfigError(f"{where}: a {kind} distribution of this parameter needs max (valid range {rng})")
    dist = Distribution(kind, a, b, lo, hi)
    if _mass_in_bounds(dist) < MIN_MASS_IN_BOUNDS:
        raise ConfigError(f"{where}: [min, max] = [{lo:g}, {hi:g}] holds almost none of the distribution")
    return dist


def _mass_in_bounds(d: Distribution) -> float:
    def cdf(x: float) -> float:
        if x == -math.inf:
            return 0.0
        if x == math.inf:
            return 1.0
        if d.kind == "normal":
            z = (x - d.a) / d.b if d.b > 0 else math.copysign(math.inf, x - d.a)
        else:
            if x <= 0.0:
                return 0.0
            z = math.log(x / d.a) / d.b if d.b > 0 else math.copysign(math.inf, x - d.a)
        return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0))) if math.isfinite(z) else float(z > 0)

    if d.b == 0.0:
        return float(d.lo <= d.a <= d.hi)
    return cdf(d.hi) - cdf(d.lo)


@dataclass(frozen=True)
class Perturbations:
    """The distributions of a study, by kind and parameter (only the parameters the study sets)."""

    kinds: dict[str, dict[str, Distribution]] = field(default_factory=dict)

    @staticmethod
    def parse(tables: Mapping[str, Any], where: str = "montecarlo") -> Perturbations:
        """Parse ``{kind: {param: number or distribution}}``; unknown kinds and parameters are errors."""
        kinds: dict[str, dict[str, Distribution]] = {}
        for kind, table in tables.items():
            if kind not in KINDS:
                raise ConfigError(f"{where}.{kind}: unknown perturbation; valid: {', '.join(KINDS)}")
            if not isinstance(table, Mapping) or not table:
                raise ConfigError(f"{where}.{kind}: must be a table of parameters; valid: {_names(kind)}")
            params = {p.name: p for p in KINDS[kind]}
            dists: dict[str, Distribution] = {}
            for name, value in table.items():
                if name not in params:
                    raise ConfigError(
                        f"{where}.{kind}.{name}: unknown parameter of {kind}; valid: {_names(kind)}"
                    )
                dists[name] = parse_distribution(f"{where}.{kind}.{name}", value, params[name])
            kinds[kind] = {p.name: dists[p.name] for p in KINDS[kind] if p.name in dists}
        return Perturbations({k: kinds[k] for k in KINDS if k in kinds})

    def classes(self, combined: bool) -> tuple[str, ...]:
        """The study's perturbation classes: one per kind, then 'combined' (every kind at once)."""
        return tuple(self.kinds) + ((COMBINED_CLASS,) if combined and self.kinds else ())

    def kinds_of(self, cls: str) -> tuple[str, ...]:
        """The kinds a class draws."""
        if cls == NOMINAL_CLASS:
            return ()
        if cls == COMBINED_CLASS:
            return tuple(self.kinds)
        return (cls,)

    def check_robot(self, robot, where: str = "montecarlo") -> None:  # noqa: ANN001 - models.robots.Robot
        """ConfigError if a parameter does not apply to ``robot`` (e.g. ``model.p1`` on an MJCF arm)."""
        for kind, dists in self.kinds.items():
            for p in KINDS[kind]:
                if p.name in dists and p.robots != "all" and (p.robots == "eddm") != robot.is_eddm:
                    only = "the eddm arm" if p.robots == "eddm" else "MJCF arms"
                    raise ConfigError(f"{where}.{kind}.{p.name}: applies to {only} only, not to {robot.key}")

    def columns(self, robot) -> tuple[str, ...]:  # noqa: ANN001
        """Names of the sampled values for ``robot``: ``kind.param`` or ``kind.param.K`` (K from 1)."""
        cols: list[str] = []
        for kind in self.kinds:
            for p, count in self._expanded(kind, robot):
                cols.extend(
                    [f"{kind}.{p.name}"]
                    if count is None
                    else [f"{kind}.{p.name}.{k + 1}" for k in range(count)]
                )
        return tuple(cols)

    def _expanded(self, kind: str, robot) -> list[tuple[Param, int | None]]:  # noqa: ANN001
        """(parameter, count or None for one value) that a sample of ``kind`` draws for ``robot``."""
        dists = self.kinds[kind]
        out = []
        for p in KINDS[kind]:
            if p.per == "any":
                continue
            if p.robots != "all" and (p.robots == "eddm") != robot.is_eddm:
                continue
            if p.name not in dists and not (kind == "model" and "scale" in dists):
                continue
            count = {"one": None, "joint": robot.n, "body": _n_bodies(robot)}[p.per]
            out.append((p, count))
        return out

    def draw(self, cls: str, index: int, seed: int, robot) -> Sample:  # noqa: ANN001
        """Sample ``index`` of class ``cls`` for ``robot`` (a function of seed, index, class and kind)."""
        values: dict[str, np.ndarray] = {}
        flat: dict[str, float] = {}
        magnitude = 0.0
        for kind in self.kinds_of(cls):
            dists = self.kinds[kind]
            rng = stream(seed, index, f"{cls}.{kind}", 0)
            for p, count in self._expanded(kind, robot):
                dist = dists.get(p.name) or dists["scale"]
                drawn = dist.draw(rng, count)
                if p.name == "count":
                    drawn = np.round(drawn)
                values[f"{kind}.{p.name}"] = drawn if count is not None else drawn[:1]
                names = (
                    [f"{kind}.{p.name}"]
                    if count is None
                    else [f"{kind}.{p.name}.{k + 1}" for k in range(count)]
                )
                flat.update(zip(names, (float(v) for v in drawn), strict=True))
                span = dist.span(p.nominal)
                if span > 0.0:
                    magnitude = max(magnitude, float(np.max(np.abs(drawn - p.nominal))) / span)
        return Sample(cls, int(index), int(seed), values, flat, min(magnitude, 1.0))


def _names(kind: str) -> str:
    return ", ".join(p.name for p in KINDS[kind])


def _n_bodies(robot) -> int:  # noqa: ANN001
    if robot.is_eddm:
        return 2
    from models.perturb import moving_bodies

    cached = getattr(robot, "_study_bodies", None)
    if cached is None:
        cached = moving_bodies(robot.arm.plant_model())
        robot._study_bodies = cached
    return len(cached)


def stream(seed: int, index: int, name: str, part: int) -> np.random.Generator:
    """The random stream ``part`` of perturbation ``name`` ('CLASS.KIND') of sample ``index``."""
    return np.random.default_rng([int(seed), int(index), zlib.crc32(name.encode()), int(part)])


@dataclass(frozen=True)
class Sample:
    """One drawn sample: its identity, the drawn values and their magnitude."""

    cls: str
    """Its class ('nominal', a kind, or 'combined')."""
    index: int
    """Its index in the class, from 0."""
    seed: int
    """The study seed."""
    values: dict[str, np.ndarray]
    """Drawn values by ``kind.param``: (1,) or (n_joints,) / (n_bodies,)."""
    flat: dict[str, float]
    """Drawn values by column name (``kind.param`` or ``kind.param.K``)."""
    magnitude: float
    """Largest deviation from nominal of any drawn value, relative to its distribution's span, in [0, 1]."""

    def has(self, kind: str) -> bool:
        """True if the sample draws this kind."""
        return any(k.split(".", 1)[0] == kind for k in self.values)

    def get(self, kind: str, param: str, default: float = 0.0) -> float:
        """A scalar value (the default if not drawn)."""
        v = self.values.get(f"{kind}.{param}")
        return default if v is None else float(v[0])

    def vector(self, kind: str, param: str) -> np.ndarray | None:
        """A per-joint or per-body value, or None if not drawn."""
        return self.values.get(f"{kind}.{param}")

    def process_stream(self, kind: str) -> np.random.Generator:
        """The run-time random stream of one kind (noise, pulse times)."""
        return stream(self.seed, self.index, f"{self.cls}.{kind}", 1)


def nominal_sample(seed: int = 0) -> Sample:
    """The sample of a nominal (unperturbed) run."""
    return Sample(NOMINAL_CLASS, 0, seed, {}, {}, 0.0)
