"""Tests of `python -m bench golden --results DIR`: every golden run exactly once, readable, to its tolerance."""

import math
from pathlib import Path

import pytest

from bench.cli import main
from bench.paper import golden
from bench.results import COLUMNS, ResultsFile


def _row(label: str, entry: dict) -> dict:
    row = {name: (math.nan if typ is float else 0 if typ is int else "") for name, typ in COLUMNS}
    row.update(label=label, config="{}", **entry)
    return row


def _results(tmp_path: Path, edit=None) -> Path:
    """A results folder whose runs.csv holds exactly the golden entries (edit(rows) may change them)."""
    rows = [_row(label, e) for label, e in golden.read().items()]
    if edit is not None:
        rows = edit(rows)
    out = tmp_path / "res"
    ResultsFile(out / "runs.csv").start(rows)
    return out


def _golden(results: Path, capsys) -> tuple[int, str, str]:
    code = main(["golden", "--results", str(results)])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_tolerance_is_the_contract():
    """RTOL is 1e-9: a move of 1e-8 relative is reported, 1e-10 is not (an entry without a stored rtol)."""
    assert golden.RTOL == 1e-9
    g = {"a": {"run_id": "x", "ise": 1.0, "overshoot_pct": 0.0, "status": "ok"}}
    assert golden.diff({"a": dict(g["a"], ise=1.0 + 1e-10)}, g) == []
    assert len(golden.diff({"a": dict(g["a"], ise=1.0 + 1e-8)}, g)) == 1


def test_each_run_is_held_to_its_stored_tolerance():
    """A run stored with rtol 1e-7 passes a move of 5e-8 and fails one of 2e-7; another stored with the
    default fails 5e-8: tolerances are per run."""
    g = {
        "loose": {"run_id": "x", "ise": 2.0, "overshoot_pct": 0.0, "status": "ok", "rtol": 1e-7},
        "tight": {"run_id": "y", "ise": 2.0, "overshoot_pct": 0.0, "status": "ok", "rtol": 1e-9},
    }
    ours = {k: dict(v, ise=2.0 * (1 + 5e-8)) for k, v in g.items()}
    (line,) = golden.diff(ours, g)
    assert line.startswith("~ tight:") and "tolerance 1e-09" in line
    assert len(golden.diff({k: dict(v, ise=2.0 * (1 + 2e-7)) for k, v in g.items()}, g)) == 2


def test_tolerances_are_ten_times_the_measured_spread():
    """with_tolerances: rtol = max(1e-9, 10 x the largest relative spread over the environments), rounded
    to 3 digits; a run that changes status, or is missing, in another environment is a problem line."""
    base = {
        "a": {"run_id": "a", "ise": 1.0, "overshoot_pct": 0.0, "status": "ok"},
        "b": {"run_id": "b", "ise": 4.0, "overshoot_pct": 0.0, "status": "ok"},
    }
    others = {
        "e1": {"a": dict(base["a"], ise=1.0 + 3e-9), "b": dict(base["b"])},
        "e2": {"a": dict(base["a"], ise=1.0 - 1.23456e-8), "b": dict(base["b"], ise=4.0 * (1 + 1e-12))},
    }
    out, problems = golden.with_tolerances(base, others)
    assert problems == []
    assert out["a"]["rtol"] == pytest.approx(1.23e-7, rel=1e-12)
    assert out["b"]["rtol"] == golden.RTOL
    flipped = {"e1": {"a": dict(base["a"], status="unstable")}}
    _, problems = golden.with_tolerances(base, flipped)
    assert any("a is unstable there, ok here" in p for p in problems)
    assert any("b is missing" in p for p in problems)


def test_the_golden_values_themselves_pass(tmp_path, capsys):
    """A runs.csv holding exactly the golden entries passes, exit 0, with the count of runs."""
    code, out, _ = _golden(_results(tmp_path), capsys)
    assert code == 0, out
    assert out.startswith(f"all {len(golden.read())} ISE values equal")


def _unreadable(t: Path, kind: str) -> Path:
    if kind == "nonexistent":
        return t / "nonexistent_dir"
    if kind == "a-file":
        (t / "f").write_text("x")
        return t / "f"
    (t / "r").mkdir()
    if kind == "empty-runs-csv":
        (t / "r" / "runs.csv").write_text("")
    elif kind == "cut-header":
        (t / "r" / "runs.csv").write_text("run_id,label,al")
    return t / "r"


@pytest.mark.parametrize(
    "kind,needle",
    [
        ("nonexistent", "does not exist"),
        ("a-file", "is not a folder"),
        ("no-runs-csv", "no runs.csv"),
        ("empty-runs-csv", "is empty"),
        ("cut-header", "header"),
    ],
)
def test_unreadable_results_fail_with_one_line(tmp_path, capsys, kind, needle):
    """No folder, a file, no runs.csv, an empty one or a cut header: one line naming it, exit 2."""
    code, out, err = _golden(_unreadable(tmp_path, kind), capsys)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and needle in err, err


def _append_raw(results: Path, text: str) -> None:
    with (results / "runs.csv").open("a", newline="") as fh:
        fh.write(text)


def _first_label() -> str:
    return sorted(golden.read())[0]


@pytest.mark.parametrize(
    "damage,needles",
    [
        ("drop-one", ["- {label}: missing"]),
        ("duplicate", ["! duplicate: {label}: 2 rows"]),
        ("torn", ["torn", "- {label}: missing"]),
        ("nul", ["NUL", "- {label}: missing"]),
        ("non-numeric", ["'abc' is not a float", "- {label}: missing"]),
        ("moved", ["~ {label}: ISE"]),
        ("extra", ["+ an extra run"]),
        ("failed", ["status failed vs ok"]),
    ],
)
def test_every_missing_duplicate_or_unparsable_row_fails(tmp_path, capsys, damage, needles):
    """A row missing, twice, torn, NUL-filled, non-numeric, moved by 1e-8, extra or failed: exit 1, named."""
    label = _first_label()

    def edit(rows):
        first = next(r for r in rows if r["label"] == label)
        rest = [r for r in rows if r is not first]
        if damage == "drop-one":
            return rest
        if damage == "duplicate":
            return [*rows, dict(first)]
        if damage == "moved":
            return [*rest, dict(first, ise=first["ise"] * (1 + 1e-8))]
        if damage == "extra":
            return [*rows, _row("an extra run", dict(golden.read()[label], run_id="extra"))]
        if damage == "failed":
            return [*rest, dict(first, status="failed")]
        return rest + [first] if damage == "torn" else rest

    results = _results(tmp_path, edit)
    text = (results / "runs.csv").read_text()
    if damage in ("nul", "non-numeric"):
        ResultsFile(results / "runs.csv").append(_row(label, golden.read()[label]))
        lines = (results / "runs.csv").read_text().splitlines(keepends=True)
        last = lines[-1]
        if damage == "nul":
            last = "\x00" * len(last) + "\r\n"
        else:
            last = last.replace(repr(float(golden.read()[label]["ise"])), "abc", 1)
        (results / "runs.csv").write_text("".join(lines[:-1]) + last)
    if damage == "torn":  # the last row (the first label's) cut in the middle
        (results / "runs.csv").write_text(text[: len(text) - 40])
    code, out, err = _golden(results, capsys)
    assert code == 1, out + err
    assert out.startswith("golden check failed: ")
    for needle in needles:
        assert needle.format(label=label) in out, out


def test_update_refuses_a_damaged_results_folder(tmp_path, capsys, monkeypatch):
    """--update --results with an unparsable row writes nothing and exits 1."""
    written = []
    monkeypatch.setattr(golden, "write", lambda entries, path=golden.GOLDEN_PATH: written.append(entries))
    results = _results(tmp_path)
    _append_raw(results, "\x00" * 30 + "\r\n")
    assert main(["golden", "--results", str(results), "--update"]) == 1
    assert written == [] and "not updating" in capsys.readouterr().out


def test_results_of_both_plants_may_come_from_two_folders(tmp_path, capsys):
    """--results A B merges the folders (one per plant); a folder given twice is every run duplicated."""
    mujoco = _results(tmp_path / "m", lambda rows: [r for r in rows if "plant=mujoco" in r["label"]])
    euler = _results(tmp_path / "e", lambda rows: [r for r in rows if "plant=mujoco" not in r["label"]])
    assert main(["golden", "--results", str(mujoco), str(euler)]) == 0
    assert main(["golden", "--results", str(mujoco)]) == 1
    assert "plant=euler: missing" in capsys.readouterr().out
    assert main(["golden", "--results", str(mujoco), str(euler), str(euler)]) == 1
    assert "! duplicate: " in capsys.readouterr().out


def test_a_measured_delay_row_is_left_out_of_the_comparison(tmp_path, capsys):
    """A row marked deterministic = False (a --delay measured run) is neither compared nor reported
    as "not in the golden file"; the same row marked deterministic fails the check."""

    def add_measured(deterministic: bool):
        def edit(rows):
            extra = dict(rows[0], label="measured " + rows[0]["label"], deterministic=deterministic)
            return [*rows, extra]

        return edit

    code, out, _ = _golden(_results(tmp_path / "a", add_measured(False)), capsys)
    assert code == 0, out
    code, out, _ = _golden(_results(tmp_path / "b", add_measured(True)), capsys)
    assert code != 0 and "measured " in out
