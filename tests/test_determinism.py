"""Determinism across processes: the same runs give bit-identical numbers in fresh interpreters."""

import subprocess
import sys

SCRIPT = """
from bench.runner import RunSpec, run
from bench.scenarios import Scenario
sc = Scenario(dist="Cf+Zu", levels=((0, 0), (1.13, 1.10)), t_changes=(0.15,), t_end=0.9, zu_time=0.7)
for spec in (RunSpec.make("mpc-npln", sc, Nu=4, solver="proxsuite"),
             RunSpec.make("mpc-no", sc, Nu=3, solver="proxsuite"),
             RunSpec.make("mpc-npln", Scenario(ref="step", dist="Cf+P1", t_end=1.8), Nu=2, solver="proxsuite"),
             RunSpec.make("mpc-no", Scenario(ref="step", dist="Cf+P1", t_end=1.8), Nu=2)):
    r = run(spec)
    print(r.x.tobytes().hex()[-64:], repr(r.metrics["ise"]))
"""


def test_same_numbers_in_fresh_processes():
    """MPC-NPLn and MPC-NO (proxsuite QPs, and MPC-NO on the default compiled QP) give bit-identical
    trajectories in four fresh processes.

    Memory layout differs between processes; without the active-set polish of controllers.qp the
    last bits of ProxQP's answers followed it (about half of the processes disagreed).
    """
    outs = {
        subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True).stdout
        for _ in range(4)
    }
    assert len(outs) == 1, outs


ARM_SCRIPT = """
from bench.runner import RunSpec
from bench.study.loop import draw_sample, perturbed_run
from bench.study.spec import load_study
study = load_study("studies/arms_robustness.toml")
b = next(i for i, s in enumerate(study.bases) if s.algo == "mpc-npln" and "panda" in s.scenario.robot)
item = study.item_of(f"{study.base_ids[b]}/delay/0")
base = study.bases[b]
spec = RunSpec.make(base.algo, base.scenario, **dict(base.options), solver="proxsuite")
result = perturbed_run(spec, draw_sample(study, item))
print(result.x.tobytes().hex()[-64:], repr(result.metrics["ise"]))
"""


def test_a_panda_run_with_spurious_multipliers_is_the_same_in_fresh_processes(menagerie):
    """The Panda's MPC-NPLn on proxsuite under an unmodelled plant delay (the arms study's first delay
    sample): ProxQP leaves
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
