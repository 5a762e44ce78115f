"""The compiled kernels on a 7-DOF Menagerie arm (the Panda): closed loops equal the reference path.

The Panda's MPCs run on the compiled chain dynamics (models.fast.chain) and the compiled
condensation and QP data (models.fast.mpc, models.fast.qp); ``kernel="python"`` runs the readable
NumPy/Pinocchio path. Both closed loops must give the same torques up to rounding: 1e-9 of the
torque scale for the MPC-NPLs; 1e-6 for MPC-NO, whose Gauss-Newton SQP turns rounding-level
differences of its sensitivities J (the compiled chain derivatives against Pinocchio's) into
about 1e-7 N m of torque on the Panda, as the same relative noise of 1e-15 injected into the
reference path's J does.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bench.runner import RunSpec, run
from bench.scenarios import Scenario

PANDA = "menagerie:franka_emika_panda"


def _scenario() -> Scenario:
    base = Scenario(robot=PANDA, dist="nominal", Tc=0.005)
    fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(base)}
    fields.update(t_end=0.7, t_changes=(0.05,), t_move=0.15, levels=base.levels[:2])  # checked: 0.5 s settled
    return Scenario(**fields)


@pytest.mark.parametrize(
    ("algo", "options"),
    [("mpc-npln", {}), ("mpc-npln", {"solver": "goldfarb-idnani"}), ("mpc-npla", {}), ("mpc-no", {})],
)
def test_panda_closed_loop_compiled_equals_reference(menagerie, algo, options):
    sc = _scenario()
    ref = run(RunSpec.make(algo, sc, kernel="python", **options))
    fast = run(RunSpec.make(algo, sc, kernel="compiled", **options))
    assert ref.status == fast.status == "ok"
    umax = float(np.max(np.abs(ref.u_applied))) + 1.0
    tol = 1e-6 if algo == "mpc-no" else 1e-9
    np.testing.assert_allclose(fast.u_applied, ref.u_applied, rtol=0.0, atol=tol * umax)
    assert np.max(np.abs(ref.u_applied[-1])) > 0.1  # the arm was really driven
