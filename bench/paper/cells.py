"""The paper's Tables 1-5 as data (read from the transcription) and the run behind every cell."""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from bench.runner import RunSpec
from bench.scenarios import Scenario as _Scenario
from bench.scenarios import canonical_disturbance, parse_delay

TABLES_PATH = Path(__file__).with_name("data") / "paper_tables.json"
"""A verbatim copy of shared/paper/tables.json (the transcription of the published tables)."""

ALGO_NAMES = {
    "MPC-NO": "mpc-no",
    "MPC-NPLn": "mpc-npln",
    "MPC-NPLa": "mpc-npla",
    "MPC-NPL": "mpc-npln",
    "CTC-PID": "ctc-pid",
    "CTC-PID2dof": "ctc-pid2dof",
}


@dataclass(frozen=True)
class Cell:
    """One published number and the run that reproduces it."""

    table: int
    row: str
    """Row label as in the paper, e.g. 'Cf+Zu, Nu=2'."""
    column: str
    """Column label as in the paper, e.g. 'MPC-NPLn'."""
    paper_ise: float
    spec: RunSpec
    paper_overshoot_pct: float | None = None


@cache
def paper_tables() -> dict:
    """The transcribed tables (tables.json)."""
    return json.loads(TABLES_PATH.read_text())


def _mpc(algo: str, scen: _Scenario, Nu: int, N: int | None = None) -> RunSpec:
    return RunSpec.make(algo, scen, Nu=Nu) if N is None else RunSpec.make(algo, scen, Nu=Nu, N=N)


SIDE_BY_SIDE = {
    name: f"{ctc} / {mpc}"
    for ctc, mpc in (("none", "Cf"), ("Zu", "Cf+Zu"), ("P1", "Cf+P1"))
    for name in (ctc, mpc)
}
"""Tables 3 and 4 put CTC's disturbance (its model has Coulomb friction) beside MPC's on one row."""

PAPER_PLANTS = {"paper": "mujoco", "paper-euler": "euler"}
"""Grid names of the paper grid on each plant."""


@cache
def paper_cells(plant: str = "mujoco") -> list[Cell]:
    """Every cell of Tables 1-5 with the run that reproduces it (defaults of ASSUMPTIONS.md).

    ``plant`` selects the simulated plant of every run: 'mujoco' (default) or 'euler', the
    paper's own explicit-Euler simulation.
    """
    tabs = paper_tables()

    def Scenario(**kw):  # noqa: N802 - every cell's scenario on the chosen plant
        return _Scenario(plant=plant, **kw)

    cells: list[Cell] = []
    mpc_cols = ("MPC-NO", "MPC-NPLn", "MPC-NPLa")
    for number, ref in ((1, "cubic"), (2, "step")):
        for row in tabs[f"table{number}"]["rows"]:
            scen = Scenario(ref=ref, dist=row["disturbance"])
            for col in mpc_cols:
                spec = _mpc(ALGO_NAMES[col], scen, row["Nu"])
                cells.append(Cell(number, f"{row['disturbance']}, Nu={row['Nu']}", col, row[col], spec))
    for number, ref, ctc in ((3, "cubic", "ctc-pid"), (4, "step", "ctc-pid2dof")):
        for row in tabs[f"table{number}"]["rows"]:
            scen = Scenario(ref=ref, dist=canonical_disturbance(row["disturbance"]))
            algo = ALGO_NAMES[row["algorithm"]]
            spec = RunSpec.make(algo, scen) if algo == ctc else _mpc(algo, scen, 2)
            cells.append(
                Cell(
                    number,
                    SIDE_BY_SIDE[row["disturbance"]],
                    row["algorithm"],
                    row["ISE"],
                    spec,
                    row.get("overshoot_pct"),
                )
            )
    for row in tabs["table5"]["rows"]:
        Tc = float(row["Tc"])
        delay = parse_delay(row["delay"], Tc)
        label = f"Tc={Tc:g}, delay={row['delay']}"
        for col, value in row.items():
            if col in ("Tc", "N", "delay"):
                continue
            algo_name, dist = col.split(" ", 1)
            scen = Scenario(ref="cubic", dist=canonical_disturbance(dist), Tc=Tc, delay=delay)
            algo = ALGO_NAMES[algo_name]
            spec = _mpc(algo, scen, 2, int(row["N"])) if algo.startswith("mpc") else RunSpec.make(algo, scen)
            cells.append(Cell(5, label, col, value, spec))
    return cells


def paper_grid(plant: str = "mujoco") -> list[RunSpec]:
    """The distinct runs behind all cells, in table order."""
    seen: dict[str, RunSpec] = {}
    for cell in paper_cells(plant):
        seen.setdefault(cell.spec.run_id(), cell.spec)
    return list(seen.values())
