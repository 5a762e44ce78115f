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
