"""Scenarios: the robot, reference trajectories, disturbances, sampling period, delay and plant of one run.

Generic over any arm (``robot``): references and levels are n-vectors, an external torque can
act on any joint, and each arm has defaults (levels, the Zu torque) from :mod:`models.robots`.
For the EDDM arm the paper's presets of :mod:`bench.paper.presets` are the defaults, and the
paper's disturbance names keep their meaning (ASSUMPTIONS.md §3).

Disturbances are written as ``+``-joined parts:

- EDDM: ``Cf`` (its Coulomb friction, always in the plant; aliases ``none``, ``nominal``),
  ``Cf+Zu`` (alias ``Zu``), ``Cf+P1`` (alias ``P1``), ``payload:KG``;
- any other arm: ``nominal`` (nothing added), any combination of ``Cf`` (Coulomb friction the
  model lacks, added to the plant), ``Zu`` (an external torque step) and ``P1`` (a 1 kg payload
  on the last body) or ``payload:KG``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from bench.paper import presets
from controllers.defaults import default_horizon
from models.errors import ConfigError
from models.robots import PlantSpec, Robot, load_robot
from models.validation import check_float, check_int

REFERENCES = ("cubic", "step")
DISTURBANCES = ("Cf", "Cf+Zu", "Cf+P1", "payload:KG")
"""The EDDM's disturbance names (the paper's)."""
ARM_DISTURBANCES = ("nominal", "Cf", "Zu", "P1", "payload:KG")
"""The parts of an MJCF arm's disturbance, joined by '+'."""
PLANTS = ("mujoco", "euler")
DIST_ALIASES = presets.DIST_ALIASES
DEFAULT_LEVELS = presets.DEFAULT_LEVELS
DEFAULT_N = presets.DEFAULT_N
__all__ = ["Scenario", "canonical_disturbance", "default_horizon", "parse_delay", "parse_levels"]

MAX_T_END = 600.0  # [s]
"""Longest simulation horizon accepted [s]."""
MAX_DELAY = 1000
"""Longest computational delay accepted [samples]."""
MAX_PAYLOAD = 1000.0  # [kg]
"""Heaviest payload accepted [kg]."""
MAX_TORQUE = 1e6  # [N m]
"""Largest external torque accepted [N m]."""


def _payload_part(part: str) -> str:
    try:
        mass = float(part.split(":", 1)[1])
    except ValueError:
        mass = math.nan
    if not (math.isfinite(mass) and 0.0 <= mass <= MAX_PAYLOAD):
        raise ConfigError(
            f"dist: payload mass must be a number in [0, {MAX_PAYLOAD:g}] [kg], as in payload:1.0, got {part!r}"
        )
    return f"payload:{mass:g}"


def canonical_disturbance(name: str, robot: str = "eddm") -> str:
    """Map a disturbance name (or the paper's CTC alias) to its canonical form for ``robot``, or raise."""
    if not isinstance(name, str):
        raise ConfigError(f"dist: must be a string, got {name!r}")
    if robot == "eddm":
        name = DIST_ALIASES.get(name, name)
        if name in ("Cf", "Cf+Zu", "Cf+P1"):
            return name
        if name.startswith("payload:"):
            return _payload_part(name)
        valid = ", ".join(DISTURBANCES + tuple(DIST_ALIASES))
        raise ConfigError(f"dist: unknown disturbance {name!r}; valid: {valid}")
    parts = [p.strip() for p in name.split("+")]
    order = {"Cf": 0, "Zu": 1}
    seen: dict[int, str] = {}
    for part in parts:
        if part == "nominal" and len(parts) == 1:
            return "nominal"
        if part in order:
            key, canon = order[part], part
        elif part == "P1":
            key, canon = 2, "P1"
        elif part.startswith("payload:"):
            key, canon = 2, _payload_part(part)
        else:
            raise ConfigError(
                f"dist: unknown disturbance {name!r} for {robot}; valid: nominal, or parts of "
                "Cf, Zu, P1, payload:KG joined by '+'"
            )
        if key in seen:
            raise ConfigError(f"dist: {name!r} names the same kind of disturbance twice")
        seen[key] = canon
    return "+".join(seen[k] for k in sorted(seen))


def parse_delay(value: str | int, Tc: float) -> int:
    """'0', 'Tc' (one sample) or an integer number of samples 0 <= d <= MAX_DELAY."""
    if isinstance(value, bool):
        d = -1
    elif isinstance(value, int):
        d = value
    elif isinstance(value, str) and value.strip() in ("Tc", "tc"):
        d = 1
    else:
        try:
            d = int(str(value).strip())
        except ValueError:
            d = -1
    if not 0 <= d <= MAX_DELAY:
        raise ConfigError(f"delay: must be 0, Tc or a whole number of samples in [0, {MAX_DELAY}], got {value!r}")
    return d


def parse_levels(text: str, n: int | None = None) -> tuple[tuple[float, ...], ...]:
    """Parse levels written as 'q1,q2,...;q1,q2,...;...' [rad] (n values each when n is given)."""
    try:
        levels = tuple(tuple(float(v) for v in part.split(",")) for part in text.split(";"))
    except (ValueError, AttributeError):
        levels = ()
    width = {len(lv) for lv in levels}
    ok = len(levels) >= 2 and len(width) == 1 and all(all(map(math.isfinite, lv)) for lv in levels)
    if ok and n is not None and width != {n}:
        ok = False
    if not ok:
        each = f"{n} numbers" if n else "one number per joint"
        raise ConfigError(
            f"levels: must be at least two levels of {each} [rad] separated by ';', e.g. "
            f"'0,0;1.13,1.10;1.05,2.86', got {text!r}"
        )
    return levels


@dataclass(frozen=True)
class Scenario:
    """One closed-loop experiment (everything but the controller); the defaults are the paper's §3.1."""

    ref: str = "cubic"
    """Reference shape: 'cubic' (cubic moves of t_move) or 'step'."""
    dist: str = "Cf"
    """Disturbance (see the module docstring); EDDM: 'Cf', 'Cf+Zu', 'Cf+P1' or 'payload:KG'."""
    Tc: float = 0.005
    """Controller sampling period [s]; an integer multiple of Tp."""
    delay: int = 0
    """Computational delay in samples (1 = the paper's tau_u = Tc)."""
    plant: str = "mujoco"
    """Simulated plant: 'mujoco' (MJCF) or 'euler' (the paper's explicit Euler)."""
    levels: tuple[tuple[float, ...], ...] | None = None
    """Reference levels [rad], each (n,): the start and the target after each change; None = the robot's."""
    t_changes: tuple[float, ...] = (0.15, 1.5)
    """Times of the reference changes [s]."""
    t_move: float = 0.5
    """Duration of one cubic move [s]."""
    t_end: float = 2.5
    """Simulation horizon [s], at most MAX_T_END."""
    zu_torque: float | None = None
    """Zu: torque added to joint zu_joint [N m]; None = the robot's default (EDDM: 4 N m; other arms: 25 % of that
    joint's limit)."""
    zu_time: float = 1.25
    """Zu: time from which the torque acts [s]."""
    payload_distance: float | None = None
    """payload:KG: distance of the point mass [m] (EDDM: from joint 2 along link 2); None = default."""
    Tp: float = 1e-4
    """Plant integration step [s]."""
    robot: str = "eddm"
    """The arm: 'eddm', 'menagerie:NAME[/ENTRY]' or 'mjcf:PATH'."""
    zu_joint: int | None = None
    """Zu: the joint (index from 0) the torque acts on; None = the robot's default (EDDM: 1, joint 2)."""
    delay_source: str = "fixed"
    """Real-time mode: 'fixed' (the sample delay ``delay``), 'measured' (each torque acts after the
    controller's own measured compute time, rounded up to whole Tp) or 'trace' (after the times of
    ``delay_trace``); see :func:`compute_substeps`."""
    compute_scale: float = 1.0
    """Real-time mode: multiplies each compute time (emulates a slower target CPU), > 0."""
    delay_trace: str | None = None
    """Real-time mode 'trace': a text file of compute times [us], one per sample ('#' comments allowed)."""

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.robot, str):
            raise ConfigError(f"robot: must be a string, got {self.robot!r}")
        rob = load_robot(self.robot)
        set_(self, "robot", rob.key)
        if self.ref not in REFERENCES:
            raise ConfigError(f"ref: unknown reference {self.ref!r}; valid: {', '.join(REFERENCES)}")
        set_(self, "dist", canonical_disturbance(self.dist, rob.key))
        if self.plant not in PLANTS:
            raise ConfigError(f"plant: unknown plant {self.plant!r}; valid: {', '.join(PLANTS)}")
        set_(self, "Tc", check_float("tc", self.Tc, 0.0, 0.1, lo_open=True, unit=" [s]"))
        set_(self, "delay", check_int("delay", self.delay, 0, MAX_DELAY, " samples"))
        set_(self, "t_end", check_float("t_end", self.t_end, 0.0, MAX_T_END, lo_open=True, unit=" [s]"))
        samples = self.t_end / self.Tc
        if round(samples) < 1 or abs(round(samples) - samples) > 1e-9 * max(1.0, samples):
            lo, hi = math.floor(samples) * self.Tc, (math.floor(samples) + 1) * self.Tc
            nearest = f"{hi:g} s" if lo <= 0.0 else f"{lo:g} or {hi:g} s"
            raise ConfigError(
                f"t_end: must be a whole number of samples of Tc = {self.Tc:g} s, got {self.t_end!r} s "
                f"({samples:.6g} samples); the nearest are {nearest}"
            )
        for name in ("t_move", "Tp"):
            set_(self, name, check_float(name, getattr(self, name), 0.0, MAX_T_END, lo_open=True, unit=" [s]"))
        set_(self, "zu_time", check_float("zu_time", self.zu_time, -MAX_T_END, MAX_T_END, unit=" [s]"))
        if self.zu_joint is None:
            set_(self, "zu_joint", _zu_default(rob)[0])
        set_(self, "zu_joint", check_int("zu_joint", self.zu_joint, 0, rob.n - 1, f" (a joint of {rob.key})"))
        if self.zu_torque is None:
            set_(self, "zu_torque", _zu_default(rob, self.zu_joint)[1])
        set_(self, "zu_torque", check_float("zu_torque", self.zu_torque, -MAX_TORQUE, MAX_TORQUE, unit=" [N m]"))
        if self.payload_distance is not None:
            set_(self, "payload_distance", check_float("payload_distance", self.payload_distance, 0.0, 10.0, True, False, " [m]"))
        if self.levels is None:
            set_(self, "levels", presets.DEFAULT_LEVELS if rob.is_eddm else rob.default_levels())
        try:
            levels = tuple(tuple(float(v) for v in lv) for lv in self.levels)
        except (TypeError, ValueError):
            raise ConfigError(f"levels: must be a list of levels, each {rob.n} numbers [rad], got {self.levels!r}") from None
        if any(len(lv) != rob.n or not all(map(math.isfinite, lv)) for lv in levels):
            raise ConfigError(f"levels: each level needs {rob.n} finite numbers [rad] for {rob.key}, got {self.levels!r}")
        set_(self, "levels", levels)
        try:
            t_changes = tuple(check_float("t_changes", t, 0.0, MAX_T_END) for t in self.t_changes)
        except TypeError:
            raise ConfigError(f"t_changes: must be a list of times [s], got {self.t_changes!r}") from None
        set_(self, "t_changes", t_changes)
        if len(self.levels) != len(self.t_changes) + 1:
            raise ConfigError(
                f"levels: need {len(self.t_changes) + 1} levels for {len(self.t_changes)} reference "
                f"changes (set the change times with --changes / t_changes), got {len(self.levels)}"
            )
        if any(b <= a for a, b in zip(self.t_changes, self.t_changes[1:], strict=False)) or any(
            not (0.0 <= t < self.t_end) for t in self.t_changes
        ):
            raise ConfigError(
                f"t_changes: must be strictly increasing times in [0, t_end = {self.t_end:g} s), one per "
                f"reference change, got {self.t_changes!r}"
            )
        self._check_disturbance_options(rob)
        if not isinstance(self.delay_source, str) or self.delay_source not in DELAY_SOURCES:
            valid = ", ".join(DELAY_SOURCES)
            raise ConfigError(f"delay_source: must be one of {valid}, got {self.delay_source!r}")
        set_(self, "compute_scale", check_float("compute_scale", self.compute_scale, 0.0, 1e6, True, False))
        if self.delay_source == "fixed" and self.compute_scale != 1.0:
            raise ConfigError(
                f"compute_scale: applies to a real-time mode (delay_source measured or trace), got "
                f"{self.compute_scale:g} with delay_source 'fixed'"
            )
        if self.delay_source != "fixed" and self.delay:
            raise ConfigError(
                f"delay: a real-time mode ({self.delay_source}) replaces the fixed delay; got "
                f"delay={self.delay} (model a delay in the MPC with its own 'delay' option)"
            )
        if self.delay_source == "trace":
            if not isinstance(self.delay_trace, str) or not self.delay_trace:
                raise ConfigError("delay_trace: the 'trace' mode needs a file of compute times [us]")
            trace = read_delay_trace(self.delay_trace)
            if len(trace) < self.n_samples:
                raise ConfigError(
                    f"delay_trace: {self.delay_trace} has {len(trace)} compute times, the run needs "
                    f"{self.n_samples} (one per sample)"
                )
        elif self.delay_trace is not None:
            raise ConfigError(f"delay_trace: given, but delay_source is {self.delay_source!r}, not 'trace'")
        if self.delay >= self.n_samples:
            raise ConfigError(
                f"delay: {self.delay} samples is not shorter than the run ({self.n_samples} samples of Tc); "
                "no torque would ever act"
            )

    def _check_disturbance_options(self, rob: Robot) -> None:
        """Zu must act within the run; Zu's and the payload's settings must not be given without them."""
        parts = self._parts()
        if "Zu" in parts:
            last = (self.n_samples - 1) * self.Tc  # the last sample whose interval the torque can act over
            if self.zu_time - 1e-9 > last:
                raise ConfigError(
                    f"dist: Zu acts from zu_time = {self.zu_time:g} s, but the last control interval of the "
                    f"run starts at {last:g} s (t_end = {self.t_end:g} s): Zu would never act; set t_end > "
                    f"{self.zu_time:g} s, an earlier zu_time, or a dist without Zu"
                )
        else:
            joint, torque = _zu_default(rob)
            for name, value, default in (
                ("zu_torque", self.zu_torque, torque),
                ("zu_joint", self.zu_joint, joint),
                ("zu_time", self.zu_time, presets.ZU_TIME),
            ):
                if value != default:
                    shown = value + 1 if name == "zu_joint" else value
                    raise ConfigError(
                        f"{name}: set to {shown:g}, but dist {self.dist!r} has no Zu, so it would not act; "
                        "add Zu to dist or leave it out"
                    )
        if self.payload_distance is not None and self.payload is None:
            raise ConfigError(
                f"payload_distance: set to {self.payload_distance:g} m, but dist {self.dist!r} carries no "
                f"payload (payload:KG{'' if rob.is_eddm else ' or P1'}), so it would not act; leave it out"
            )

    # -- derived ------------------------------------------------------------------------------
    @property
    def robot_obj(self) -> Robot:
        """The :class:`models.robots.Robot` of this scenario."""
        return load_robot(self.robot)

    @property
    def n_joints(self) -> int:
        """Number of joints of the robot."""
        return self.robot_obj.n

    @property
    def n_samples(self) -> int:
        """Number of control samples Nsym over the horizon."""
        return int(round(self.t_end / self.Tc))

    def _parts(self) -> set[str]:
        return set(self.dist.split("+"))

    @property
    def payload(self) -> tuple[float, float] | None:
        """(mass [kg], distance [m]) of a physical payload, or None."""
        for part in self._parts():
            if part.startswith("payload:") or (part == "P1" and not self.robot_obj.is_eddm):
                mass = 1.0 if part == "P1" else float(part.split(":", 1)[1])
                rob = self.robot_obj
                if rob.is_eddm:
                    from models.eddm.mjcf import DEFAULT_PAYLOAD_DISTANCE

                    default = DEFAULT_PAYLOAD_DISTANCE
                else:
                    default = rob.default_payload_distance()
                r = default if self.payload_distance is None else self.payload_distance
                return (mass, float(r))
        return None

    def plant_spec(self) -> PlantSpec:
        """What the plant must simulate (the controllers never see it)."""
        rob = self.robot_obj
        parts = self._parts()
        payload = self.payload
        lumped = None
        if rob.is_eddm and "P1" in parts:
            from models.eddm.params import P1

            lumped = P1
        return PlantSpec(
            kind=self.plant,
            lumped=lumped,
            payload_mass=payload[0] if payload else 0.0,
            payload_distance=payload[1] if payload else None,
            coulomb=(not rob.is_eddm) and "Cf" in parts,
            Tp=self.Tp,
        )

    @property
    def has_external_torque(self) -> bool:
        """Whether :meth:`external_torque` is ever nonzero (the Zu disturbance)."""
        return "Zu" in self._parts()

    def external_torque(self, t: float) -> np.ndarray:
        """External joint torque acting from time t over the next control interval [N m], (n,)."""
        tau = np.zeros(self.n_joints)
        if "Zu" in self._parts() and t >= self.zu_time - 1e-9:
            tau[self.zu_joint] = self.zu_torque
        return tau

    def reference(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reference position, velocity and acceleration at times t, each (len(t), n).

        Cubic: ``q = a + (b - a)(3 s^2 - 2 s^3)``, ``s = (t - t0) / t_move`` clipped to [0, 1].
        Step: ``q`` jumps at t0; velocity and acceleration are zero.
        """
        t = np.asarray(t, dtype=float)
        levels = np.asarray(self.levels, dtype=float)
        q = np.repeat(levels[:1], len(t), axis=0)
        qd = np.zeros_like(q)
        qdd = np.zeros_like(q)
        for i, t0 in enumerate(self.t_changes):
            delta = levels[i + 1] - levels[i]
            if self.ref == "step":
                q += np.where((t >= t0 - 1e-12)[:, None], delta, 0.0)
                continue
            T = self.t_move
            s = np.clip((t - t0) / T, 0.0, 1.0)[:, None]
            inside = ((t > t0) & (t < t0 + T))[:, None]
            q += delta * (3 * s**2 - 2 * s**3)
            qd += np.where(inside, delta * (6 * s - 6 * s**2) / T, 0.0)
            qdd += np.where(inside, delta * (6 - 12 * s) / T**2, 0.0)
        return q, qd, qdd

    @property
    def deterministic(self) -> bool:
        """False for the 'measured' real-time mode: its torques depend on this machine's timing."""
        return self.delay_source != "measured"

    def label(self) -> str:
        """A short human-readable description (the EDDM's without the robot's name, as in the paper grid)."""
        d = {0: "0", 1: "Tc"}.get(self.delay, f"{self.delay}")
        if self.delay_source != "fixed":
            d = "measured" if self.delay_source == "measured" else f"trace:{self.delay_trace}"
            if self.compute_scale != 1.0:
                d += f"x{self.compute_scale:g}"
        text = f"{self.ref} {self.dist} Tc={self.Tc:g} delay={d} plant={self.plant}"
        return text if self.robot == "eddm" else f"{self.robot} {text}"


DELAY_SOURCES = ("fixed", "measured", "trace")
"""Values of Scenario.delay_source."""


def read_delay_trace(path: str) -> tuple[float, ...]:
    """Compute times of a delay trace: one number per line, in microseconds [us]; '#' starts a comment.

    The runner applies sample k's torque after ``trace[k] * compute_scale`` (k from 0; extra
    values are ignored). Raises ConfigError naming ``delay_trace`` on an unreadable file or value.
    """
    return _read_trace(str(path))


@functools.lru_cache(maxsize=32)
def _read_trace(path: str) -> tuple[float, ...]:
    from models.files import MAX_TRACE_BYTES, read_text

    text = read_text(path, "delay_trace", MAX_TRACE_BYTES)
    out: list[float] = []
    for i, line in enumerate(text.splitlines(), 1):
        item = line.split("#", 1)[0].strip()
        if not item:
            continue
        try:
            value = float(item)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value >= 0.0):
            raise ConfigError(f"delay_trace: line {i} of {path} must be a compute time >= 0 [us], got {item!r}")
        out.append(value)
    return tuple(out)


def compute_substeps(compute_us: float, scale: float, Tp: float) -> int:
    """Whole plant substeps of ``Tp`` [s] that a compute time [us] times ``scale`` spans, rounded up.

    A torque computed at sample k starts to act this many substeps after k Tc (0: at once); a
    relative 1e-9 absorbs the rounding of times that are exact multiples of Tp.
    """
    steps = compute_us * 1e-6 * scale / Tp
    return max(0, math.ceil(steps - 1e-9 * max(1.0, steps)))


def _zu_default(rob: Robot, joint: int | None = None) -> tuple[int, float]:
    """(joint, torque [N m]) of Zu: the EDDM's preset (4 N m), else a share of the limit of the joint it acts on."""
    if rob.is_eddm:
        return presets.ZU_JOINT, presets.ZU_TORQUE
    return rob.default_zu(joint)
