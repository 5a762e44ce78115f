"""The registry: entries with defaults and capabilities, users' controllers by register() and by entry point."""

from __future__ import annotations

import dataclasses
import sys
import textwrap

import numpy as np
import pytest

from bench.runner import RunSpec, run
from bench.scenarios import Scenario
from controllers import registry
from controllers.registry import ALGORITHMS, ENTRY_POINT_GROUP, Context, entry
from models.eddm.analytic import EddmAnalytic
from models.errors import ConfigError

PLUGIN = textwrap.dedent(
    '''
    """A user's controller, exposed through the eddm_bench.controllers entry-point group."""
    import dataclasses

    import numpy as np

    from controllers.base import Diagnostics, StepResult
    from controllers.registry import Entry


    @dataclasses.dataclass(frozen=True)
    class PdConfig:
        kp: float = 300.0
        """Proportional gain [N m/rad]."""


    class Pd:
        horizon = 0

        def __init__(self, config, Tc, robot):
            self.kp = config.kp
            self.u_max = robot.u_max
            self.n = robot.n

        def reset(self, x0, u_prev=None):
            pass

        def step(self, x, ref):
            u = self.kp * (ref.q[0] - x[: self.n]) - 30.0 * x[self.n :]
            return StepResult(np.clip(u, -self.u_max, self.u_max), Diagnostics())


    def entries():
        return [Entry("user-pd", Pd, PdConfig, description="a user's PD")]
    '''
)


@pytest.fixture()
def plugin(tmp_path, monkeypatch):
    """A distribution on sys.path (and PYTHONPATH, for spawned workers) with one entry point."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "user_pd_plugin.py").write_text(PLUGIN)
    dist = site / "user_pd_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: user-pd-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\nuser-pd = user_pd_plugin:entries\n")
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setenv("PYTHONPATH", str(site) + ":" + __import__("os").environ.get("PYTHONPATH", ""))
    monkeypatch.setattr(registry, "_ENTRIES", {})
    monkeypatch.setattr(registry, "_PLUGINS_LOADED", False)
    yield site
    sys.modules.pop("user_pd_plugin", None)


def test_entry_point_controller_runs_in_a_sweep_with_two_workers(plugin, tmp_path):
    """A controller exposed by entry point is known to --algo and to spawned sweep workers (2 jobs)."""
    from bench.sweep import sweep

    assert "user-pd" in registry.algorithms()
    specs = [
        RunSpec.make(
            "user-pd", Scenario(t_end=0.65, t_changes=(0.05,), t_move=0.1, levels=((0, 0), (0.1, 0.1))), kp=k
        )
        for k in (200.0, 300.0, 400.0)
    ]
    rows = sweep(specs, tmp_path / "out", grid="plugin", jobs=2, progress=False)
    assert len(rows) == 3 and all(r["status"] == "ok" for r in rows), [r["reason"] for r in rows]
    local = run(specs[1])
    by_id = {r["run_id"]: r for r in rows}
    assert by_id[specs[1].run_id()]["ise"] == local.metrics["ise"]


def test_paper_entries_carry_defaults_and_capabilities():
    """MPC entries fill N from Tc, T_ref for steps and the loop delay; CTC entries need no horizon."""
    ctx = Context(0.0025, "step", 1, EddmAnalytic(), "eddm")
    opts = registry.resolve_options("mpc-npln", ctx, {})
    assert opts["N"] == 26 and opts["t_ref"] == 0.95 and opts["delay"] == 1
    assert registry.resolve_options("mpc-npln", ctx, {"delay_aware": False})["delay"] == 0
    assert "predictive" in entry("mpc-no").capabilities and "predictive" not in entry("ctc-pid").capabilities
    assert registry.algorithms()[:5] == ALGORITHMS


@pytest.mark.parametrize("value", ["false", "yes", 1, None])
def test_delay_aware_must_be_a_boolean(value):
    """delay_aware takes true or false only: a string 'false' must not act as true."""
    ctx = Context(0.005, "cubic", 1, EddmAnalytic(), "eddm")
    with pytest.raises(ConfigError, match="^delay_aware: must be true or false"):
        registry.resolve_options("mpc-npln", ctx, {"delay_aware": value})


def test_register_and_unregister(monkeypatch):
    """register() adds a controller (a second time is an error unless replace), unregister() removes it."""

    @dataclasses.dataclass(frozen=True)
    class Cfg:
        gain: float = 1.0

    class Hold:
        horizon = 0

        def __init__(self, config, Tc, robot):
            self.n = robot.n

        def reset(self, x0, u_prev=None):
            pass

        def step(self, x, ref):
            from controllers.base import Diagnostics, StepResult

            return StepResult(np.zeros(self.n), Diagnostics())

    monkeypatch.setattr(registry, "_ENTRIES", dict(registry.entries()))
    registry.register("hold", Hold, Cfg)
    with pytest.raises(ConfigError, match="already registered"):
        registry.register("hold", Hold, Cfg)
    registry.register("hold", Hold, Cfg, replace=True)
    with pytest.raises(ConfigError, match="paper's algorithms"):
        registry.unregister("mpc-no")
    registry.unregister("hold")
    assert "hold" not in registry.algorithms()


def test_algorithm_names_ignore_case_and_suggest_the_nearest():
    """'MPC-NPLn' (as the prose writes it) is mpc-npln, also in a spec's label; a typo names the nearest."""
    assert registry.canonical_name("MPC-NPLn") == "mpc-npln"
    assert entry("CTC-PID").name == "ctc-pid"
    spec = RunSpec.make("MPC-NPLn", Scenario())
    assert spec.algo == "mpc-npln" and spec.label().startswith("mpc-npln |")
    assert spec.run_id() == RunSpec.make("mpc-npln", Scenario()).run_id()
    did_you_mean = r"^algo: unknown algorithm 'mpc-nplm' \(did you mean 'mpc-npln'\?\); valid: "
    with pytest.raises(ConfigError, match=did_you_mean):
        registry.canonical_name("mpc-nplm")
    with pytest.raises(ConfigError, match=r"^algo: unknown algorithm 'zzz'; valid: ") as err:
        entry("zzz")
    assert "did you mean" not in str(err.value)


def test_options_a_controller_would_not_use_are_errors():
    """MPC-NPLa takes no QP options and no output limits, only MPC-NO takes the SQP options, and
    delay_aware = false needs a loop delay: each such option is an error naming why, before anything runs."""
    from bench.runner import RunSpec
    from bench.scenarios import Scenario
    from models.errors import ConfigError

    for algo, option, value in (
        ("mpc-npla", "solver", "daqp"),
        ("mpc-npla", "qp_eps_abs", 1e-9),
        ("mpc-npla", "y_min", (-1.0, -1.0)),
        ("mpc-npla", "slack_penalty", 10.0),
        ("mpc-npln", "max_iter", 3),
        ("mpc-npla", "warm_start", True),
        ("mpc-npln", "delay_aware", False),
    ):
        with pytest.raises(ConfigError, match=f"^{option}: .*, so it would not act; leave it out$"):
            RunSpec.make(algo, Scenario(), **{option: value}).resolved()
    RunSpec.make("mpc-no", Scenario(), max_iter=3, solver="daqp").resolved()
    RunSpec.make("mpc-npln", Scenario(delay=1), delay_aware=False).resolved()
    with pytest.raises(ConfigError, match="^delay_aware: the MPC's own delay is given"):
        RunSpec.make("mpc-npln", Scenario(delay=1), delay_aware=False, delay=0).resolved()
