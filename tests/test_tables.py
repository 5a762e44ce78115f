"""Tests of the tables report and the claims checker, on the paper's own numbers and on ours."""

import json
import math

import pytest

from bench.paper import TABLES_PATH, paper_cells, paper_grid, paper_tables
from bench.paper.claims import check_claims
from bench.tables import format_csv, format_markdown
from tests.conftest import SHARED_TABLES


def _rows_from_paper():
    rows = {}
    for cell in paper_cells():
        rows[cell.spec.run_id()] = {
            "run_id": cell.spec.run_id(),
            "status": "ok",
            "reason": "",
            "ise": cell.paper_ise,
            "overshoot_pct": math.nan if cell.paper_overshoot_pct is None else cell.paper_overshoot_pct,
        }
    return rows


def test_vendored_tables_equal_the_shared_transcription():
    """bench/data/paper_tables.json is a verbatim copy of shared/paper/tables.json (when present)."""
    if not SHARED_TABLES.exists():
        pytest.skip("shared/paper/tables.json is not beside this checkout")
    assert json.loads(TABLES_PATH.read_text()) == json.loads(SHARED_TABLES.read_text())


def test_every_published_cell_has_a_run():
    """Every number of Tables 1-5 maps to one cell; cells that are the same run share it."""
    cells = paper_cells()
    t = paper_tables()
    expected = 3 * len(t["table1"]["rows"]) + 3 * len(t["table2"]["rows"]) + len(t["table3"]["rows"])
    expected += len(t["table4"]["rows"]) + 4 * len(t["table5"]["rows"])
    assert len(cells) == expected == 84
    assert len(paper_grid()) < len(cells)  # Table 3/4/5 repeat runs of Tables 1/2


def test_claims_hold_on_the_papers_own_numbers():
    """Fed the published numbers, the claims checker finds every claim of §3 true."""
    rows = _rows_from_paper()
    claims = check_claims(lambda cell: rows.get(cell.spec.run_id()))
    assert len(claims) == 8
    assert all(c.holds for c in claims), [c.key for c in claims if not c.holds]


def test_claims_detect_a_contradiction():
    """If CTC-PID were better under Zu, the Table 3 claim is reported as not reproduced."""
    rows = _rows_from_paper()
    for cell in paper_cells():
        if cell.table == 3 and cell.column == "CTC-PID" and cell.row == "Zu / Cf+Zu":
            rows[cell.spec.run_id()]["ise"] = 1e-6
    claims = {c.key: c for c in check_claims(lambda cell: rows.get(cell.spec.run_id()))}
    assert claims["mpc_vs_ctc_cubic"].holds is False
    assert claims["npln_close_to_no"].holds is True


def test_report_lays_out_every_table_with_ratios():
    """The Markdown report has Tables 1-5, ratio 1.00 on paper numbers, a summary, claims and deviations."""
    text = format_markdown(_rows_from_paper(), None)
    for n in range(1, 6):
        assert f"## Table {n}." in text
    assert "84/84 within ±10 %" in text
    assert "Known deviations" in text and "ASSUMPTIONS.md §1" in text
    assert "| **Cf, Nu=2** | 0.0321 | 0.0321 | 1.00 |" in text
    csv_text = format_csv(_rows_from_paper())
    assert csv_text.count("\n") == 85


def test_missing_results_are_shown_not_invented():
    """With no results, every cell shows '-' and the claims are 'not evaluated'."""
    text = format_markdown({}, None)
    assert "0/84 within ±10 %" in text and "84 cells missing" in text
    assert "not evaluated" in text


def test_peers_table_pairs_each_peer_with_ours():
    """The peers table puts a peer beside our controller of the same scenario and options, with the relative ISE."""
    import pytest

    pytest.importorskip("casadi", reason="the peers need the 'peers' extra: pip install -e '.[peers]'")
    from bench.results import row_from_result
    from bench.runner import RunSpec, run
    from bench.scenarios import Scenario
    from bench.tables import format_peers_markdown, peer_records

    sc = Scenario(dist="Cf+Zu", t_end=0.5, t_changes=(0.15,), levels=((0, 0), (0.4, 0.3)), zu_time=0.3)
    rows = {}
    for algo in ("mpc-no", "casadi-sqp"):
        row = row_from_result(run(RunSpec.make(algo, sc, tol=1e-10) if algo == "mpc-no" else RunSpec.make(algo, sc)))
        rows[row["run_id"]] = row
    (rec,) = peer_records(rows)
    assert rec["peer"] == "casadi-sqp" and rec["ours"] == "mpc-no"
    assert abs(rec["rel"]) < 1e-3 and rec["within"] is True
    text = format_peers_markdown([rec])
    assert "| casadi-sqp |" in text and "1 of 1 peer runs within" in text


def test_grid_table_tells_runs_apart_by_their_delay():
    """Two runs that differ only in the loop delay (the delay-vs-horizon study) get a delay column, in order."""
    from bench.results import failed_row
    from bench.runner import RunSpec
    from bench.scenarios import Scenario
    from bench.tables import format_grid_markdown

    rows = {}
    for delay in (1, 0):
        spec = RunSpec.make("mpc-npln", Scenario(Tc=0.01, delay=delay), N=10)
        row = failed_row(spec, "") | {"status": "ok", "ise": 1e-4 * (1 + delay)}
        rows[row["run_id"]] = row
    lines = format_grid_markdown(rows, None).splitlines()
    header = next(line for line in lines if line.startswith("| robot"))
    assert "| delay [samples] |" in header
    body = [line for line in lines if line.startswith("| eddm")]
    assert len(body) == 2 and body[0].split(" | ")[0] == body[1].split(" | ")[0]
    column = header.split(" | ").index("delay [samples]")
    assert [line.split(" | ")[column] for line in body] == ["0", "1"]
