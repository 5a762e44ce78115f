"""Determinism across processes: the same runs give bit-identical numbers in fresh interpreters."""

import subprocess
import sys

SCRIPT = """
from bench.runner import RunSpec, run
from bench.scenarios import Scenario
sc = Scenario(dist="Cf+Zu", levels=((0, 0), (1.13, 1.10)), t_changes=(0.15,), t_end=0.9, zu_time=0.7)
for spec in (RunSpec.make("mpc-npln", sc, Nu=4), RunSpec.make("mpc-no", sc, Nu=3),
             RunSpec.make("mpc-npln", Scenario(ref="step", dist="Cf+P1", t_end=1.8), Nu=2)):
    r = run(spec)
    print(r.x.tobytes().hex()[-64:], repr(r.metrics["ise"]))
"""


def test_same_numbers_in_fresh_processes():
    """MPC-NPLn and MPC-NO (proxsuite QPs) give bit-identical trajectories in four fresh processes.

    Memory layout differs between processes; without the active-set polish of controllers.qp the
    last bits of ProxQP's answers followed it (about half of the processes disagreed).
    """
    outs = {
        subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True).stdout
        for _ in range(4)
    }
    assert len(outs) == 1, outs


ARM_SCRIPT = """
from bench.study.loop import replay
from bench.study.spec import load_study
result, _ = replay(load_study("studies/arms_robustness.toml"), "ea5830eb2a98/delay/0")
print(result.x.tobytes().hex()[-64:], repr(result.metrics["ise"]))
"""


def test_a_panda_run_with_spurious_multipliers_is_the_same_in_fresh_processes(menagerie):
    """The Panda's MPC-NPLn under an unmodelled plant delay (a robustness-study sample): ProxQP leaves
    small multipliers on rows that are not active in most of its QPs. Before the polish dropped them
    (controllers.qp.tight_multipliers), the polish was refused in about 170 of 191 QPs, ProxQP's raw
    answers went on, and three processes gave three ISEs (1e-12 apart)."""
    import os
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, MENAGERIE_ROOT=str(menagerie))
    outs = {
        subprocess.run(
            [sys.executable, "-c", ARM_SCRIPT], capture_output=True, text=True, check=True, cwd=root, env=env
        ).stdout
        for _ in range(3)
    }
    assert len(outs) == 1, outs
