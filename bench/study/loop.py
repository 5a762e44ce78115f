"""The perturbed closed loop: the plant behind imperfect actuators and sensors, and one perturbed run.

:func:`perturbed_run` is :func:`bench.runner.run` with a :class:`bench.study.perturbations.Sample`
applied to the plant side only, through the runner's hooks (``plant``, ``measure``, ``acted``):
the controller is built from the nominal context (``spec.context()``) by the runner itself, the
plant's model is perturbed through MjSpec (:mod:`models.perturb`) and wrapped in a
:class:`PerturbedPlant`. It is the runner's own loop, metrics and status classes, so with the
nominal sample it gives the runner's result bit for bit (tests/test_study_loop.py). The recorded
states are the plant's true ones, so ISE and errors measure the real tracking.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from bench.runner import RunResult, RunSpec, run
from bench.scenarios import Scenario
from bench.study.perturbations import PLANT_KINDS, Sample
from models.errors import ConfigError
from models.robots import CF_FRACTION, Robot

LAG_RESOLUTION = 4
"""An actuator lag of time constant tau is resolved on segments of at most tau / LAG_RESOLUTION."""


class PerturbedPlant:
    """A plant seen through imperfect actuators and sensors (the :class:`models.plants.Plant` verbs).

    Per control interval of ``n`` substeps, the torque ``u`` given to :meth:`step` becomes the
    *command* after the extra input delay (``delay`` plus a uniform jitter, in whole substeps,
    never overtaking an earlier command; zero torque before the first one arrives). The torque
    reaching the joints follows the command through a first-order lag ``tau`` (exact: each
    segment applies the mean of the exponential response over it), plus Gaussian torque noise
    drawn once per interval. External torque pulses add to ``tau_ext``. The interval is split
    into segments at every change, each one ``plant.step`` call; with none of these effects it
    is one call with the arguments unchanged. :meth:`measure` adds Gaussian noise to the state
    and optionally low-passes the measured velocity.

    Parameters
    ----------
    plant : the (possibly model-perturbed) plant.
    sample : the drawn perturbations.
    Tc : control period [s].
    t_end : run horizon [s] (pulses fall inside it).
    """

    def __init__(self, plant, sample: Sample, Tc: float, t_end: float) -> None:  # noqa: ANN001
        self.plant = plant
        self.n = plant.n
        self.dt = plant.dt
        self.u_max = np.asarray(plant.u_max, dtype=float)
        n = self.n
        self.n_sub = int(round(Tc / self.dt))
        # measurement noise and velocity filter
        self.q_sigma = sample.get("measurement", "q_sigma")
        self.qd_sigma = sample.get("measurement", "qd_sigma")
        tau_f = sample.get("measurement", "filter_tau")
        self._alpha = math.exp(-Tc / tau_f) if tau_f > 0.0 else 0.0
        self._meas_rng = sample.process_stream("measurement") if sample.has("measurement") else None
        self._qd_filtered: np.ndarray | None = None
        # torque noise
        self.torque_sigma = sample.get("torque_noise", "sigma") * self.u_max
        self._torque_rng = sample.process_stream("torque_noise") if sample.has("torque_noise") else None
        # actuator lag
        self.lag_tau = sample.get("lag", "tau")
        self._lag_chunk = (
            max(1, min(self.n_sub, int(self.lag_tau / (LAG_RESOLUTION * self.dt)))) if self.lag_tau > 0 else 0
        )
        self._torque = np.zeros(n)
        # input delay
        self.delay_steps = int(round(sample.get("delay", "delay") / self.dt))
        self.jitter_steps = sample.get("delay", "jitter") / self.dt
        self._delay_rng = sample.process_stream("delay") if self.jitter_steps > 0 else None
        self._delayed = self.delay_steps > 0 or self.jitter_steps > 0
        self._queue: deque[tuple[int, np.ndarray]] = deque()
        self._command = np.zeros(n)
        self._last_activation = 0
        # external torque pulses: (first substep, end substep, joint, torque [N m])
        self.pulses: list[tuple[int, int, int, float]] = []
        count = int(sample.get("pulses", "count"))
        if count > 0:
            rng = sample.process_stream("pulses")
            duration = sample.get("pulses", "duration", 0.02)
            amplitude = sample.get("pulses", "amplitude")
            width = max(1, int(round(duration / self.dt)))
            last = max(0, int(round(t_end / self.dt)) - width)
            for _ in range(count):
                start = int(rng.integers(0, last + 1))
                joint = int(rng.integers(0, n))
                sign = 1.0 if rng.random() < 0.5 else -1.0
                self.pulses.append((start, start + width, joint, sign * amplitude * float(self.u_max[joint])))
            self.pulses.sort()
        self._k = 0
        self.applied = np.zeros(n)
        """Mean torque sent to the plant over the last interval (before its clipping) [N m], (n,)."""
        self.external = np.zeros(n)
        """Mean external torque over the last interval, pulses included [N m], (n,)."""

    def acted(self) -> tuple[np.ndarray, np.ndarray]:
        """What acted over the last interval, (:attr:`applied`, :attr:`external`): the runner's ``acted``."""
        return self.applied, self.external

    # -- the Plant verbs ----------------------------------------------------------------------
    def reset(self, q, qd, t: float = 0.0) -> None:  # noqa: ANN001
        """Reset the plant, the actuator and the filter (zero torque, nothing in flight)."""
        self.plant.reset(q, qd, t)
        self._k = 0
        self._torque = np.zeros(self.n)
        self._command = np.zeros(self.n)
        self._queue.clear()
        self._last_activation = 0
        self._qd_filtered = None

    @property
    def state(self) -> np.ndarray:
        """The plant's true ``[q; qd]``, (2n,)."""
        return self.plant.state

    @property
    def time(self) -> float:
        """Simulated time [s]."""
        return self.plant.time

    def measure(self, x: np.ndarray) -> np.ndarray:
        """What the controller measures of the true state ``x`` (2n,): noisy, velocity filtered."""
        if self._meas_rng is None:
            return x
        n = self.n
        z = self._meas_rng.standard_normal(2 * n)
        q = x[:n] + self.q_sigma * z[:n]
        qd = x[n:] + self.qd_sigma * z[n:]
        if self._alpha > 0.0:
            if self._qd_filtered is None:
                self._qd_filtered = qd
            else:
                self._qd_filtered = self._alpha * self._qd_filtered + (1.0 - self._alpha) * qd
            qd = self._qd_filtered
        return np.concatenate([q, qd])

    def step(self, u: np.ndarray, n_substeps: int, tau_ext: np.ndarray | None = None) -> None:
        """Advance one control interval of ``n_substeps`` with the torque ``u`` [N m] (n,) computed for it."""
        k0, k1 = self._k, self._k + n_substeps
        cuts = {k0, k1}
        if self._delayed:
            jitter = (
                int(self._delay_rng.random() * (self.jitter_steps + 1)) if self._delay_rng is not None else 0
            )
            activation = max(k0 + self.delay_steps + jitter, self._last_activation)
            self._last_activation = activation
            self._queue.append((activation, np.asarray(u, dtype=float)))
            cuts.update(a for a, _ in self._queue if k0 < a < k1)
        else:
            self._command = u
        for start, end, _, _ in self.pulses:
            if start >= k1:
                break
            cuts.update(c for c in (start, end) if k0 < c < k1)
        if self._lag_chunk:
            cuts.update(range(k0 + self._lag_chunk, k1, self._lag_chunk))
        noise = (
            self.torque_sigma * self._torque_rng.standard_normal(self.n)
            if self._torque_rng is not None
            else None
        )
        applied = np.zeros(self.n)
        external = np.zeros(self.n)
        edges = sorted(cuts)
        for s, e in zip(edges[:-1], edges[1:], strict=True):
            while self._queue and self._queue[0][0] <= s:
                self._command = self._queue.popleft()[1]
            m = e - s
            torque = self._command
            if self._lag_chunk:
                h = m * self.dt
                decay = math.exp(-h / self.lag_tau)
                gap = self._torque - torque
                torque = torque + gap * (self.lag_tau / h) * (1.0 - decay)
                self._torque = self._command + gap * decay
            if noise is not None:
                torque = torque + noise
            ext = tau_ext
            for start, end, joint, value in self.pulses:
                if start > s:
                    break
                if s < end:
                    ext = np.zeros(self.n) if ext is None else np.array(ext, dtype=float)
                    ext[joint] += value
            self.plant.step(torque, m, ext)
            applied += m * np.asarray(torque, dtype=float)
            if ext is not None:
                external += m * np.asarray(ext, dtype=float)
            self._k = e
        self.applied = applied / n_substeps
        self.external = external / n_substeps


def build_plant(robot: Robot, scenario: Scenario, sample: Sample):  # noqa: ANN201 - a Plant
    """The plant of ``scenario`` with the model, friction and payload perturbations of ``sample``.

    Without any of them it is the robot's own plant (``robot.make_plant``), as in the runner.
    """
    ps = scenario.plant_spec()
    if not any(sample.has(k) for k in PLANT_KINDS):
        return robot.make_plant(ps)
    payload_mass = ps.payload_mass
    payload_distance = ps.payload_distance
    if sample.has("payload"):
        if ps.payload_mass:
            raise ConfigError("payload: the scenario already carries a payload; perturb one or the other")
        payload_mass = sample.get("payload", "mass")
        payload_distance = sample.get("payload", "distance", math.nan)
        if not math.isfinite(payload_distance):
            payload_distance = None
    if robot.is_eddm:
        return _eddm_plant(ps, sample, payload_mass, payload_distance)
    from models.perturb import ArmPerturbation, arm_plant

    if ps.kind != "mujoco":
        raise ConfigError(
            f"plant: model, friction and payload perturbations of {robot.key} need --plant mujoco"
        )
    u_max = robot.u_max
    add = sample.vector("friction", "coulomb_add")
    change = ArmPerturbation(
        mass=sample.vector("model", "mass"),
        com=sample.vector("model", "com"),
        inertia=sample.vector("model", "inertia"),
        viscous=sample.vector("friction", "viscous"),
        coulomb=sample.vector("friction", "coulomb"),
        coulomb_add=None if add is None else add * u_max,
        payload=None
        if not payload_mass
        else (
            payload_mass,
            (0.0, 0.0, robot.default_payload_distance() if payload_distance is None else payload_distance),
        ),
    )
    extra = CF_FRACTION * u_max if ps.coulomb else None
    return arm_plant(robot.arm, change, extra_coulomb=extra, Tp=ps.Tp)


def _eddm_plant(ps, sample: Sample, payload_mass: float, payload_distance: float | None):  # noqa: ANN001, ANN202
    from models.eddm.mjcf import DEFAULT_PAYLOAD_DISTANCE
    from models.eddm.params import NOMINAL
    from models.perturb import eddm_plant

    params = ps.lumped or NOMINAL
    changes: dict[str, float] = {}
    for i in range(1, 6):
        f = sample.vector("model", f"p{i}")
        if f is not None:
            changes[f"p{i}"] = getattr(params, f"p{i}") * float(f[0])
    fv = sample.vector("friction", "viscous")
    if fv is not None:
        changes.update(fv1=params.fv1 * float(fv[0]), fv2=params.fv2 * float(fv[1]))
    fc = sample.vector("friction", "coulomb")
    add = sample.vector("friction", "coulomb_add")
    f1, f2 = (1.0, 1.0) if fc is None else (float(fc[0]), float(fc[1]))
    a1, a2 = (0.0, 0.0) if add is None else (float(add[0]) * params.u_max[0], float(add[1]) * params.u_max[1])
    if fc is not None or add is not None:
        changes.update(
            fc1_pos=params.fc1_pos * f1 + a1, fc1_neg=params.fc1_neg * f1 + a1, fc2=params.fc2 * f2 + a2
        )
    if changes:
        params = params.replace(**changes, name="perturbed")
    payload = None
    if payload_mass:
        payload = (payload_mass, DEFAULT_PAYLOAD_DISTANCE if payload_distance is None else payload_distance)
    return eddm_plant(ps.kind, params, payload, ps.Tp)


def _needs_wrapper(sample: Sample) -> bool:
    return any(sample.has(k) for k in ("measurement", "torque_noise", "lag", "delay", "pulses"))


def perturbed_run(spec: RunSpec, sample: Sample) -> RunResult:
    """Simulate one closed loop (:func:`bench.runner.run`) with ``sample`` applied to the plant.

    The runner's own loop runs, with its hooks: the (model-perturbed) plant of :func:`build_plant`,
    behind a :class:`PerturbedPlant` when the sample has actuator or sensor effects, whose
    :meth:`~PerturbedPlant.measure` the controller sees. ``result.x`` holds the plant's true
    states, ``result.u_applied`` the mean torque sent to the plant over each interval and
    ``result.tau_ext`` the mean external torque (pulses included). A model that cannot be built
    raises ConfigError, as the runner does.
    """
    sc = spec.scenario
    plant = build_plant(sc.robot_obj, sc, sample)
    if not _needs_wrapper(sample):
        return run(spec, plant=plant)
    wrapped = PerturbedPlant(plant, sample, sc.Tc, sc.t_end)
    return run(spec, plant=wrapped, measure=wrapped.measure, acted=wrapped.acted)


def settled_error(result: RunResult, window: float) -> float:
    """Largest |e| [rad] over the joints in the last ``window`` seconds of the run (NaN if not reached)."""
    sc = result.spec.scenario
    k = max(0, int(round((sc.t_end - window) / sc.Tc)))
    e = np.abs(result.q_ref[k:] - result.q[k:])
    if not len(e) or not np.all(np.isfinite(e)):
        return math.nan
    return float(e.max())


# -- one study run as a row ------------------------------------------------------------------------


def draw_sample(study, item) -> Sample:  # noqa: ANN001 - a bench.study.spec.Study and Item
    """The sample of a study item (nominal for the 'nominal' class)."""
    from bench.study.perturbations import NOMINAL_CLASS, nominal_sample

    if item.cls == NOMINAL_CLASS:
        return nominal_sample(study.seed)
    robot = study.bases[item.base].scenario.robot_obj
    return study.perturbations.draw(item.cls, item.index, study.seed, robot)


def run_item(study, item) -> dict:  # noqa: ANN001
    """Run one item of a study and return its row; any failure is a failed row with the reason."""
    from bench.results import row_from_result

    spec = study.bases[item.base]
    sample = None
    try:
        sample = draw_sample(study, item)
        result = perturbed_run(spec, sample)
        row = row_from_result(result)
        row["max_abs_error_settled"] = settled_error(result, study.criteria.settle_window)
    except Exception as exc:  # recorded with its reason; the study goes on
        return failed_item_row(study, item, f"{type(exc).__name__}: {' '.join(str(exc).split())}", sample)
    return _identify(study, item, row, sample)


def failed_item_row(study, item, reason: str, sample: Sample | None = None) -> dict:  # noqa: ANN001
    """The row of an item that could not be run (its reason recorded)."""
    from bench.results import failed_row

    row = failed_row(study.bases[item.base], reason)
    row["max_abs_error_settled"] = math.nan
    return _identify(study, item, row, sample)


def _identify(study, item, row: dict, sample: Sample | None) -> dict:  # noqa: ANN001
    row.update(
        run_id=study.run_id(item),
        label=f"{row['label']} | {item.cls}#{item.index}",
        study=study.name,
        base_run_id=study.base_ids[item.base],
        perturbation=item.cls,
        sample=item.index,
        seed=study.seed,
        magnitude=sample.magnitude if sample is not None else math.nan,
    )
    if sample is not None:
        row.update(sample.flat)
    return row


def replay(study, run_id: str) -> tuple[RunResult, Sample]:  # noqa: ANN001
    """Run one row of a study again from its id (bit-identical to the study's run) with its sample."""
    item = study.item_of(run_id)
    sample = draw_sample(study, item)
    return perturbed_run(study.bases[item.base], sample), sample
