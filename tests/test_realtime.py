"""Real-time runs: each torque acts after its (measured, scaled or replayed) compute time, in whole Tp."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bench.cli import main
from bench.runner import RunSpec, run
from bench.scenarios import Scenario, compute_substeps
from controllers import registry
from controllers.base import Diagnostics, StepResult
from models.errors import ConfigError

SHORT = {
    "t_end": 0.1,
    "t_changes": (0.05,),
    "levels": ((0.0, 0.0), (0.2, 0.1)),
    "plant": "euler",
    "dist": "Cf",
}
TC, TP = 0.005, 1e-4  # [s]
N_SUB = round(TC / TP)


@dataclasses.dataclass(frozen=True)
class KnownConfig:
    """No settings."""

    gain: float = 1.0
    """Scale of the torque sequence (dimensionless)."""


class Known:
    """A controller of known output: u(k) = gain (0.5 (k + 1), -0.05 (k + 1)) [N m], whatever the state."""

    name = "known-torques"
    horizon = 0

    def __init__(self, config: KnownConfig, Tc: float, robot) -> None:  # noqa: ANN001
        self.gain = config.gain
        self.k = 0

    def reset(self, x0, u_prev=None) -> None:  # noqa: ANN001
        self.k = 0

    def step(self, x, ref) -> StepResult:  # noqa: ANN001
        self.k += 1
        return StepResult(self.gain * np.array([0.5 * self.k, -0.05 * self.k]), Diagnostics())


@pytest.fixture()
def known(monkeypatch):
    """Register the known-torque controller for one test."""
    monkeypatch.setattr(registry, "_ENTRIES", dict(registry.entries()))
    registry.register("known-torques", Known, KnownConfig, replace=True)
    return "known-torques"


def _trace(tmp_path, values_us) -> str:
    path = tmp_path / "trace.txt"
    path.write_text("# compute times [us]\n" + "\n".join(f"{v:g}" for v in values_us) + "\n")
    return str(path)


def _expected_states(spec: RunSpec, at: list[int]) -> np.ndarray:
    """The plant stepped by hand: sample k's torque from substep at[k] on (the previous one before it)."""
    sc = spec.scenario
    plant = sc.robot_obj.make_plant(sc.plant_spec())
    n = sc.n_samples
    q0 = sc.reference(np.zeros(1))[0][0]
    plant.reset(q0, np.zeros(2))
    xs = [plant.state]
    u_prev = np.zeros(2)
    for k in range(n):
        u = np.array([0.5 * (k + 1), -0.05 * (k + 1)])
        if at[k] > 0:
            plant.step(u_prev, at[k], None)
        if at[k] < N_SUB:
            plant.step(u, N_SUB - at[k], None)
        u_prev = u
        xs.append(plant.state)
    return np.array(xs)


def test_compute_substeps_rounds_up_to_whole_tp():
    """0 us acts at once, exactly one Tp after one substep, a hair more after two; the scale multiplies
    first."""
    assert compute_substeps(0.0, 1.0, TP) == 0
    assert compute_substeps(100.0, 1.0, TP) == 1
    assert compute_substeps(100.001, 1.0, TP) == 2
    assert compute_substeps(250.0, 1.0, TP) == 3
    assert compute_substeps(25.0, 4.0, TP) == 1
    assert compute_substeps(1e6, 1.0, TP) == 10_000


@pytest.mark.parametrize("compute_us", [0.0, 100.0, 250.0, 4999.0, 5000.0])
def test_trace_applies_each_torque_at_its_substep(known, tmp_path, compute_us):
    """A fixed compute time c: every torque acts from substep ceil(c / Tp), the states equal a hand-stepped
    plant."""
    sc = Scenario(**SHORT, delay_source="trace", delay_trace=_trace(tmp_path, [compute_us] * 20))
    spec = RunSpec.make(known, sc)
    res = run(spec)
    m = compute_substeps(compute_us, 1.0, TP)
    assert res.status != "failed" and res.metrics["deterministic"] is True
    np.testing.assert_array_equal(res.x, _expected_states(spec, [m] * sc.n_samples))
    if m < N_SUB:
        np.testing.assert_array_equal(res.apply_substep, m)
        np.testing.assert_array_equal(res.u_applied, res.u)  # each interval ends on its own torque
    else:  # a whole period late: a one-sample delay, and the last torque falls after the run
        np.testing.assert_array_equal(res.apply_substep[:-1], m)
        assert res.apply_substep[-1] == -1
        np.testing.assert_array_equal(res.u_applied[1:], res.u[:-1])


def test_compute_scale_and_an_overtaken_torque(known, tmp_path):
    """Scaled times move the switch; a torque later than the next one never acts (apply_substep -1)."""
    times = [100.0, 3000.0, 0.0] + [50.0] * 17  # x2: 2, 60 (beyond Tc: overtaken at substep 50 + 0), 0, 1...
    sc = Scenario(**SHORT, delay_source="trace", delay_trace=_trace(tmp_path, times), compute_scale=2.0)
    res = run(RunSpec.make(known, sc))
    assert list(res.apply_substep[:4]) == [2, -1, 0, 1]
    # sample 1's torque (1.0, -0.1) never acts: interval 1 keeps sample 0's torque throughout
    np.testing.assert_array_equal(res.u_applied[1], res.u[0])


def test_measured_mode_is_marked_not_deterministic(known):
    """--delay measured applies each torque after its own measured time; the run says it is not
    deterministic."""
    res = run(RunSpec.make(known, Scenario(**SHORT, delay_source="measured", compute_scale=1000.0)))
    assert res.metrics["deterministic"] is False
    want = [compute_substeps(c * 1e6, 1000.0, TP) for c in res.compute_s]
    overtaken = res.apply_substep < 0
    np.testing.assert_array_equal(res.apply_substep[~overtaken], np.array(want)[~overtaken])
    assert "delay=measuredx1000" in res.spec.label()


def test_bad_realtime_settings_are_refused(tmp_path):
    """A short or unreadable trace, a fixed delay with a real-time mode, or a scale <= 0: one-line
    ConfigErrors."""
    with pytest.raises(ConfigError, match="^delay_trace: .* has 3 compute times, the run needs 20"):
        Scenario(**SHORT, delay_source="trace", delay_trace=_trace(tmp_path, [1.0, 2.0, 3.0]))
    with pytest.raises(ConfigError, match="^delay_trace: cannot read"):
        Scenario(**SHORT, delay_source="trace", delay_trace=str(tmp_path / "missing.txt"))
    with pytest.raises(ConfigError, match="^delay: a real-time mode"):
        Scenario(**SHORT, delay=1, delay_source="measured")
    with pytest.raises(ConfigError, match="^compute_scale: "):
        Scenario(**SHORT, delay_source="measured", compute_scale=0.0)
    bad = tmp_path / "bad.txt"
    bad.write_text("10\n-5\n")
    with pytest.raises(ConfigError, match="^delay_trace: line 2 "):
        Scenario(**SHORT, delay_source="trace", delay_trace=str(bad))


def test_cli_realtime_options(tmp_path, capsys):
    """`run --delay measured --compute-scale S` and `--delay-trace FILE` run; misuse exits 2 with one line."""
    base = [
        "run",
        "--algo",
        "ctc-pid",
        "--ref",
        "step",
        "--t-end",
        "0.55",
        "--changes",
        "0.05",
        "--levels",
        "0,0;0.2,0.1",
        "--json",
    ]  # a short run that is still checked (ok, exit 0): it lasts 0.5 s after its step
    assert main([*base, "--delay", "measured", "--compute-scale", "2"]) == 0
    assert '"deterministic": false' in capsys.readouterr().out
    assert main([*base, "--delay-trace", _trace(tmp_path, [120.0] * 110)]) == 0
    assert '"deterministic": true' in capsys.readouterr().out
    assert main([*base, "--compute-scale", "2"]) == 2
    assert "compute-scale" in capsys.readouterr().err
    assert main([*base, "--delay", "measured", "--delay-trace", _trace(tmp_path, [1.0] * 110)]) == 2
