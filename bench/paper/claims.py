"""The paper's claims of §3, each checked on our own sweep results and stated with the numbers."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from bench.paper import Cell, paper_cells


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and whether our simulation reproduces it."""

    key: str
    statement: str
    holds: bool | None
    """True = reproduced, False = not reproduced, None = results missing."""
    evidence: str
    explanation: str = ""
    """Our best explanation, shown when the claim is not reproduced."""


Lookup = Callable[[Cell], dict | None]

DELAY_EXPLANATION = (
    "At fixed N the delay-aware MPC's ISE with tau_u = Tc is "
    "about the same or lower. The cubic reference is known over the horizon, so the delay costs little "
    "tracking, while it removes one sample of the horizon in which the torque acts; for these weights a "
    "shorter effective horizon makes the MPC markedly more aggressive (at Tc = 0.01 s, Cf+Zu, no delay: "
    "ISE 5.6e-5, 7.1e-5, 9.6e-5, 1.33e-4 for N = 10..13). Compared at equal effective horizon (delay at "
    "N + 1 against no delay at N) the delay raises ISE by 19-57 % in every case. With a prediction model "
    "integrated in 10 substeps the delay still lowers ISE at fixed N (7.7e-5 -> 6.5e-5, Tc = 0.01 s, "
    "Cf+Zu), so the one-step Euler model (3) is not the cause. "
    "Reproduce with `python -m bench sweep --grid grids/delay_vs_horizon.toml`."
)


def _ise(lookup: Lookup, cell: Cell) -> float:
    row = lookup(cell)
    return math.nan if row is None or row["status"] != "ok" else float(row["ise"])


def _find(cells: list[Cell], table: int, row: str, column: str) -> Cell:
    for c in cells:
        if c.table == table and c.row == row and c.column == column:
            return c
    raise KeyError((table, row, column))


def _verdict(checks: list[bool | None]) -> bool | None:
    if any(c is None for c in checks) or not checks:
        return None
    return all(checks)


def _cmp(ok: bool, *values: float) -> bool | None:
    return None if any(math.isnan(v) for v in values) else ok


def check_claims(lookup: Lookup, plant: str = "mujoco") -> list[Claim]:
    """Evaluate every claim; ``lookup(cell)`` returns our result row for a paper cell or None."""
    cells = paper_cells(plant)
    claims: list[Claim] = []

    def rows_of(table: int) -> list[str]:
        return list(dict.fromkeys(c.row for c in cells if c.table == table))

    # 1. NPLn within 1 % of NO (Tables 1, 2).
    checks, ev = [], []
    for t in (1, 2):
        for r in rows_of(t):
            no, npln = (_ise(lookup, _find(cells, t, r, col)) for col in ("MPC-NO", "MPC-NPLn"))
            rel = abs(npln / no - 1) if no > 0 else math.nan
            checks.append(_cmp(rel <= 0.01, rel))
            ev.append(f"T{t} {r}: {rel * 100:.2f} %")
    claims.append(
        Claim(
            "npln_close_to_no",
            "MPC-NPLn is within 1 % of MPC-NO (Tables 1, 2)",
            _verdict(checks),
            "; ".join(ev),
        )
    )

    # 2. NPLa equals NPLn for cubic references, and is worse for steps.
    checks, ev = [], []
    for r in rows_of(1):
        a, n = (_ise(lookup, _find(cells, 1, r, col)) for col in ("MPC-NPLa", "MPC-NPLn"))
        rel = abs(a / n - 1) if n > 0 else math.nan
        checks.append(_cmp(rel <= 0.01, rel))
        ev.append(f"T1 {r}: NPLa/NPLn = {a / n:.4f}")
    for r in rows_of(2):
        a, n = (_ise(lookup, _find(cells, 2, r, col)) for col in ("MPC-NPLa", "MPC-NPLn"))
        checks.append(_cmp(a > n * 1.001, a, n))
        ev.append(f"T2 {r}: NPLa/NPLn = {a / n:.4f}")
    claims.append(
        Claim(
            "npla_equal_cubic_worse_step",
            "MPC-NPLa equals MPC-NPLn (within 1 %) for cubic references and is worse for steps (Tables 1, 2)",
            _verdict(checks),
            "; ".join(ev),
        )
    )

    # 3. Nu = 2 clearly better than Nu = 1; Nu = 3 only slightly better than Nu = 2 (Table 1).
    checks, ev = [], []
    for dist in ("Cf", "Cf+Zu", "Cf+P1"):
        i1, i2, i3 = (_ise(lookup, _find(cells, 1, f"{dist}, Nu={nu}", "MPC-NPLn")) for nu in (1, 2, 3))
        r12, r23 = i1 / i2, i2 / i3
        checks.append(_cmp(r12 >= 1.5 and 1.0 < r23 < r12, r12, r23))
        ev.append(f"{dist}: ISE(Nu=1)/ISE(Nu=2) = {r12:.2f}, ISE(Nu=2)/ISE(Nu=3) = {r23:.2f}")
    claims.append(
        Claim(
            "nu_effect",
            "Nu = 2 is clearly better than Nu = 1 (ISE ratio >= 1.5) and Nu = 3 only slightly "
            "better than Nu = 2 (ratio > 1 but below the 1->2 ratio), MPC-NPLn, Table 1",
            _verdict(checks),
            "; ".join(ev),
        )
    )

    # 4. Table 3: MPC better than CTC-PID under Zu and P1; CTC-PID better without disturbance.
    checks, ev = [], []
    for ctc_row, mpc_row, mpc_better in (("none", "Cf", False), ("Zu", "Cf+Zu", True), ("P1", "Cf+P1", True)):
        c = _ise(lookup, _find(cells, 3, f"{ctc_row} / {mpc_row}", "CTC-PID"))
        m = _ise(lookup, _find(cells, 3, f"{ctc_row} / {mpc_row}", "MPC-NPLn"))
        checks.append(_cmp((m < c) if mpc_better else (c < m), c, m))
        ev.append(f"{ctc_row}: CTC-PID {c:.3e} vs MPC-NPLn {m:.3e}")
    claims.append(
        Claim(
            "mpc_vs_ctc_cubic",
            "MPC-NPLn beats CTC-PID under Zu and P1; CTC-PID is better without disturbance (Table 3)",
            _verdict(checks),
            "; ".join(ev),
        )
    )

    # 5. Table 4: MPC better than CTC-PID2dof for steps, with smaller overshoot under P1.
    checks, ev = [], []
    for ctc_row, mpc_row in (("none", "Cf"), ("Zu", "Cf+Zu"), ("P1", "Cf+P1")):
        row = f"{ctc_row} / {mpc_row}"
        cc, mc = _find(cells, 4, row, "CTC-PID2dof"), _find(cells, 4, row, "MPC-NPLn")
        c, m = _ise(lookup, cc), _ise(lookup, mc)
        checks.append(_cmp(m < c, c, m))
        ev.append(f"{ctc_row}: CTC-PID2dof {c:.4f} vs MPC-NPLn {m:.4f}")
        if ctc_row == "P1":
            rc, rm = lookup(cc), lookup(mc)
            kc = math.nan if rc is None else float(rc["overshoot_pct"])
            km = math.nan if rm is None else float(rm["overshoot_pct"])
            checks.append(_cmp(km < kc, kc, km))
            ev.append(f"P1 overshoot: CTC-PID2dof {kc:.1f} % vs MPC-NPLn {km:.1f} %")
    claims.append(
        Claim(
            "mpc_vs_ctc2dof_step",
            "MPC-NPLn beats CTC-PID2dof for step references, with smaller overshoot under P1 (Table 4)",
            _verdict(checks),
            "; ".join(ev),
        )
    )

    # 6/7/8. Table 5: MPC ISE falls as Tc falls; the delay raises ISE, less at smaller Tc.
    tcs = ("0.01", "0.005", "0.0025")
    checks6, ev6 = [], []
    delay_checks: dict[str, list] = {"MPC": [], "CTC": []}
    delay_ev: dict[str, list] = {"MPC": [], "CTC": []}
    for col in ("MPC-NPL Cf+Zu", "MPC-NPL Cf+P1", "CTC-PID Zu", "CTC-PID P1"):
        family = col[:3]
        if family == "MPC":
            for delay in ("0", "Tc"):
                vals = [_ise(lookup, _find(cells, 5, f"Tc={tc}, delay={delay}", col)) for tc in tcs]
                checks6.append(_cmp(vals[0] > vals[1] > vals[2], *vals))
                ev6.append(f"{col} delay={delay}: " + " > ".join(f"{v:.3e}" for v in vals))
        ratios = []
        for tc in tcs:
            i0 = _ise(lookup, _find(cells, 5, f"Tc={tc}, delay=0", col))
            i1 = _ise(lookup, _find(cells, 5, f"Tc={tc}, delay=Tc", col))
            ratios.append(i1 / i0)
        ok = all(r > 1 for r in ratios) and ratios[0] > ratios[1] > ratios[2]
        delay_checks[family].append(_cmp(ok, *ratios))
        delay_ev[family].append(
            f"{col}: ISE(delay)/ISE(0) = "
            + ", ".join(f"{r:.3f}" for r in ratios)
            + " for Tc = 0.01, 0.005, 0.0025"
        )
    claims.append(
        Claim("mpc_tc_effect", "MPC ISE falls as Tc falls (Table 5)", _verdict(checks6), "; ".join(ev6))
    )
    for family, key, name, why in (
        ("MPC", "delay_effect_mpc", "MPC-NPLn (delay-aware model)", DELAY_EXPLANATION),
        ("CTC", "delay_effect_ctc", "CTC-PID", ""),
    ):
        statement = f"The delay tau_u = Tc raises the ISE of {name}, and less so at smaller Tc (Table 5)"
        claims.append(Claim(key, statement, _verdict(delay_checks[family]), "; ".join(delay_ev[family]), why))
    return claims
