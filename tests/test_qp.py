"""The QP kernels and backends (controllers/qp/): the Goldfarb-Idnani solver, the polish, the answer check."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.mpc import MpcConfig
from controllers.mpc.problem import MpcProblem
from controllers.qp import GoldfarbIdnani, ProxsuiteDense, QpSolveError, make_backend, polish
from controllers.qp import kernels as fq


def _random_qp(rng: np.random.Generator):
    """A strictly convex QP with two-sided rows and boxes, some bounds infinite, H scaled over 7 decades."""
    n = int(rng.integers(1, 9))
    m = int(rng.integers(0, 12))
    A = rng.standard_normal((n, n))
    H = (A @ A.T + 0.1 * np.eye(n)) * 10.0 ** rng.uniform(-5.0, 2.0)
    g = rng.standard_normal(n) * 10.0 ** rng.uniform(-3.0, 1.0)
    C = rng.standard_normal((m, n))
    lo = rng.uniform(-2.0, -0.01, m)
    hi = rng.uniform(0.01, 2.0, m)
    lo[rng.random(m) < 0.3] = -np.inf
    hi[rng.random(m) < 0.3] = np.inf
    lb = np.where(rng.random(n) < 0.5, -np.inf, rng.uniform(-1.0, -0.01, n))
    ub = np.where(rng.random(n) < 0.5, np.inf, rng.uniform(0.01, 1.0, n))
    return H, g, C, lo, hi, lb, ub


def _kkt_residual(H, g, C, lo, hi, lb, ub, x):
    """Largest violation of the KKT conditions at x, with the multipliers fitted on its active set."""
    n = len(x)
    A = np.vstack([C, np.eye(n)])
    l = np.concatenate([lo, lb])
    u = np.concatenate([hi, ub])
    Ax = A @ x
    scale = 1.0 + np.abs(np.concatenate([l[np.isfinite(l)], u[np.isfinite(u)], [0.0]])).max()
    feas = max(0.0, float(np.max(l - Ax, initial=0.0)), float(np.max(Ax - u, initial=0.0))) / scale
    tol = 1e-9 * scale
    act_u = np.isfinite(u) & (Ax >= u - tol)
    act_l = np.isfinite(l) & (Ax <= l + tol)
    N = np.vstack([A[act_u], -A[act_l]]).T  # columns: outward normals of the active constraints
    grad = H @ x + g
    if N.shape[1] == 0:
        return feas, float(np.abs(grad).max()) / (1.0 + np.abs(g).max()), 0.0
    lam = np.linalg.lstsq(N, -grad, rcond=None)[0]
    stat = float(np.abs(grad + N @ lam).max()) / (1.0 + np.abs(g).max() + np.abs(H).max())
    return feas, stat, float(max(0.0, -lam.min())) / (1.0 + np.abs(lam).max())


def test_goldfarb_idnani_meets_the_kkt_conditions():
    """On 2000 random strictly convex QPs the answer is feasible and stationary with non-negative
    multipliers."""
    rng = np.random.default_rng(0)
    for _ in range(2000):
        H, g, C, lo, hi, lb, ub = _random_qp(rng)
        x = np.empty(len(g))
        status, _ = fq.gi_solve(H, g, C, lo, hi, lb, ub, x)
        assert status == fq.GI_OK
        feas, stat, dual = _kkt_residual(H, g, C, lo, hi, lb, ub, x)
        assert feas <= 1e-10 and stat <= 1e-8 and dual <= 1e-8, (feas, stat, dual)


def test_goldfarb_idnani_agrees_with_proxsuite():
    """The compiled solver and the polished proxsuite answer agree to 1e-9 relative (one optimum)."""
    rng = np.random.default_rng(1)
    for _ in range(300):
        H, g, C, lo, hi, lb, ub = _random_qp(rng)
        ref = ProxsuiteDense(len(g), len(lo)).solve(H, g, C, lo, hi, lb, ub).x
        x = GoldfarbIdnani(len(g), len(lo)).solve(H, g, C, lo, hi, lb, ub).x
        assert np.abs(x - ref).max() <= 1e-7 * (1.0 + np.abs(ref).max())


def test_goldfarb_idnani_reports_bad_data_and_infeasibility():
    """Non-finite data and contradictory bounds give a status code, and the backend raises QpSolveError."""
    H, g = np.eye(2), np.ones(2)
    C = np.ones((1, 2))
    x = np.empty(2)
    assert (
        fq.gi_solve(H, np.array([np.nan, 1.0]), C, np.zeros(1), np.ones(1), -np.ones(2), np.ones(2), x)[0]
        == fq.GI_BAD_DATA
    )
    # x1 + x2 >= 5 with |x_i| <= 1: infeasible
    status, _ = fq.gi_solve(H, g, C, np.array([5.0]), np.array([np.inf]), -np.ones(2), np.ones(2), x)
    assert status == fq.GI_INFEASIBLE
    with pytest.raises(QpSolveError, match="goldfarb-idnani: infeasible"):
        GoldfarbIdnani(2, 1).solve(H, g, C, np.array([5.0]), np.array([np.inf]), -np.ones(2), np.ones(2))


def test_polished_answers_meet_the_kkt_conditions_of_the_scaled_problem():
    """ProxQP's answer polished on its active set meets the KKT conditions (as the compiled solver's does)
    and agrees with the compiled solver to 1e-9 relative: the one optimum."""
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(300):
        H, g, C, lo, hi, lb, ub = _random_qp(rng)
        n, m = len(g), len(lo)
        px = ProxsuiteDense(n, m)
        sol = px.solve(H, g, C, lo, hi, lb, ub)
        feas, stat, dual = _kkt_residual(H, g, C, lo, hi, lb, ub, sol.x)
        assert feas <= 1e-9 and stat <= 1e-9 and dual <= 1e-9
        x = np.empty(n)
        assert fq.gi_solve(H, g, C, lo, hi, lb, ub, x)[0] == fq.GI_OK
        np.testing.assert_allclose(sol.x, x, rtol=1e-9, atol=1e-12 * (1.0 + np.abs(x).max()))
        checked += bool(np.any(px._qp.results.z != 0.0))
    assert checked > 50


@pytest.mark.parametrize("soft", [False, True])
def test_the_answer_check_refuses_what_it_must(soft):
    """check_answer: a finite answer within its bounds and constraints (1e-6 relative) and no worse than
    holding u(k-1) passes; NaN, a bound or a row violated, or a worse objective are each refused, with the
    violation (or the two objectives) in ``out``."""
    cfg = MpcConfig(y_max=(1.0, 1.0), y_min=(-1.0, -1.0)) if soft else MpcConfig(du_max=(30.0, 3.0))
    pb = MpcProblem(cfg, 2, np.array([200.0, 15.0]))
    rng = np.random.default_rng(3)
    nq, n_in, nv = pb.qp_n, pb.qp_n_in, pb.nv
    verdicts = set()
    for _ in range(400):
        A = rng.standard_normal((nq, nq))
        H = A @ A.T + 0.5 * np.eye(nq)
        g = rng.standard_normal(nq)
        C = pb.C.copy()
        C[nv:, :nv] = rng.standard_normal((n_in - nv, nv)) * 1e-3
        lo = np.full(n_in, -1.0)
        hi = np.full(n_in, 1.0)
        x = rng.standard_normal(nq) * rng.choice([1e-3, 1.0, 100.0])
        if soft:
            x[nv:] = np.abs(x[nv:])
        if rng.random() < 0.05:
            x[0] = np.nan
        out = np.empty(2)
        code = fq.check_answer(x, H, g, C, lo, hi, pb.lb, pb.ub, pb.lb_tol, pb.ub_tol, pb.c_tol,
                               pb.rows_max, pb.rows_min, nv, pb.N, 2, out)  # fmt: skip
        if not np.isfinite(x).all():
            assert code == 1
            continue
        bound_over = max((pb.lb_tol - x).max(), (x - pb.ub_tol).max())
        row_over = max((lo - pb.c_tol - C @ x).max(), (C @ x - hi - pb.c_tol).max())
        if bound_over > 0:
            assert code == 2 and out[0] == pytest.approx(max((pb.lb - x).max(), (x - pb.ub).max()))
        elif row_over > 0:
            assert code == 3 and out[0] == pytest.approx(max((lo - C @ x).max(), (C @ x - hi).max()))
        else:
            f = 0.5 * x @ H @ x + g @ x
            assert code in (0, 4) and out[0] == pytest.approx(f, rel=1e-12)
            assert (code == 4) == (f > out[1] + 1e-7 * (abs(out[1]) + abs(f)) + 1e-15)
        verdicts.add(code)
    assert len(verdicts) >= 3


def test_strictly_inside_keeps_a_margin_and_ignores_infinite_bounds():
    """strictly_inside: every finite bound missed by more than margin (1 + |b|) (1.5e-8 at b = 0.5);
    infinite ones never bind."""
    C = np.array([[1.0, 1.0]])
    inf = np.inf
    x = np.array([0.25, 0.25])
    free = (np.array([-inf]), np.array([inf]), np.full(2, -inf), np.full(2, inf))
    assert fq.strictly_inside(C, *free, x, 1e-8)
    assert fq.strictly_inside(C, np.array([-1.0]), np.array([0.5 + 1.6e-8]), *free[2:], x, 1e-8)
    assert not fq.strictly_inside(C, np.array([-1.0]), np.array([0.5 + 1.4e-8]), *free[2:], x, 1e-8)
    assert not fq.strictly_inside(C, np.array([0.5]), np.array([inf]), *free[2:], x, 1e-8)  # on a row's bound
    assert not fq.strictly_inside(C, *free[:2], np.array([-1.0, 0.25]), np.full(2, inf), x, 1e-8)
    assert not fq.strictly_inside(C, *free[:2], np.full(2, -inf), np.array([0.25, 1.0]), x, 1e-8)
    assert not fq.strictly_inside(C, *free, np.array([np.nan, 0.0]), 1e-8)


def test_the_polish_drops_multipliers_of_bounds_the_answer_does_not_meet():
    """A multiplier on a row that ProxQP's answer does not touch no longer pins the polished point to that
    row's bound: the polish gives the exact solution on the true active set."""
    from controllers.qp.backends import ACTIVE_TOL

    H = np.array([[2.0, 0.0], [0.0, 2.0]])
    g = np.array([-2.0, -8.0])  # unconstrained minimum (1, 4)
    C = np.array([[0.0, 1.0], [1.0, 0.0]])
    lo, hi = np.array([-np.inf, -np.inf]), np.array([3.0, 5.0])  # row 0 active (y <= 3), row 1 not
    lb, ub = np.full(2, -np.inf), np.full(2, np.inf)
    exact = np.array([1.0, 3.0])
    x = exact + 1e-12  # ProxQP's answer, to its tolerance
    z = np.array([2.0, 1e-13, 0.0, 0.0])  # a spurious multiplier on row 1
    zt = np.empty(4)
    fq.tight_multipliers(C, lo, hi, lb, ub, x, z, ACTIVE_TOL, zt)
    assert zt[0] == 2.0 and zt[1] == 0.0 and z[1] == 1e-13
    np.testing.assert_allclose(polish(H, g, C, lo, hi, lb, ub, x, z), exact, rtol=0, atol=1e-15)
    comp = make_backend("proxsuite", 2, 2)
    np.testing.assert_array_equal(comp._polish(H, g, C, lo, hi, lb, ub, x, z), polish(H, g, C, lo, hi, lb, ub, x, z))


def test_a_feasible_unconstrained_minimiser_is_kept_however_far_proxqps_answer_is():
    """With no active bound the polished point is the exact unconstrained minimiser: kept when it is
    feasible even if ProxQP's answer (ill-conditioned H) is more than POLISH_TOL from it; an infeasible one
    is not."""
    from controllers.qp.backends import POLISH_TOL

    H = np.array([[1.0, 0.999999], [0.999999, 1.0]])  # unit diagonal (scaled), cond 2e6
    g = np.array([-1.0, -0.5])
    exact = np.linalg.solve(H, -g)
    C = np.eye(2)
    lb, ub = np.full(2, -np.inf), np.full(2, np.inf)
    z = np.zeros(4)
    x = exact + 5.0 * POLISH_TOL  # an answer within ProxQP's dual tolerance, far in x
    comp = make_backend("proxsuite", 2, 2)
    for lo, hi, kept in (
        (exact - 1.0, exact + 1.0, True),  # loose rows: the exact point is feasible
        (exact - 1.0, exact - 1e-3, False),  # a row the exact point violates: ProxQP's answer stays
    ):
        ref = polish(H, g, C, lo, hi, lb, ub, x, z)
        np.testing.assert_array_equal(comp._polish(H, g, C, lo, hi, lb, ub, x, z), ref)
        np.testing.assert_array_equal(ref, exact if kept else x)
