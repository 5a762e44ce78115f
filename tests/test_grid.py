"""Tests of TOML grids: products, explicit runs, and clear errors for unknown keys and bad types."""

import pytest

from bench.grid import GRID_TEMPLATE, load_grid
from models.errors import ConfigError


def _write(tmp_path, text):
    p = tmp_path / "g.toml"
    p.write_text(text)
    return p


def test_template_grid_is_a_product(tmp_path):
    """The documented template expands to the cartesian product of its lists."""
    name, specs = load_grid(_write(tmp_path, GRID_TEMPLATE))
    assert name == "nu-and-delay"
    assert len(specs) == 2 * 2 * 3 * 2
    assert {s.scenario.delay for s in specs} == {0, 1}
    assert {dict(s.options)["Nu"] for s in specs} == {1, 2, 3}


def test_explicit_runs_override_base(tmp_path):
    """[[runs]] entries inherit [base] and may set controller options."""
    text = '[base]\nref = "step"\n[[runs]]\nalgo = "ctc-pid2dof"\nalpha = [10, 12]\nt_f = 0.2\n'
    _, specs = load_grid(_write(tmp_path, text))
    assert len(specs) == 1 and specs[0].scenario.ref == "step"
    assert dict(specs[0].options) == {"alpha": (10, 12), "t_f": 0.2}


@pytest.mark.parametrize(
    "text,match",
    [
        ('colour = "red"\n[sweep]\nalgo = ["ctc-pid"]\n', "colour: unknown top-level key"),
        ('[sweep]\nalgo = ["ctc-pid"]\nNu = [2]\n', "Nu: unknown key for ctc-pid"),
        ('[sweep]\nalgo = ["mpc-npln"]\ntc = ["fast"]\n', "tc must be float or int"),
        ('[sweep]\nalgo = ["mpc-npln"]\nN = [1]\nNu = [2]\n', "N"),
        ('[sweep]\nalgo = ["warp-drive"]\n', "algo: unknown algorithm"),
        ('[sweep]\nalgo = "ctc-pid"\n', "sweep.algo must be a non-empty list"),
        ("[sweep\n", "not valid TOML"),
        ('[sweep]\nalgo = ["mpc-npln"]\ndist = ["Cf+X"]\n', "dist: unknown disturbance"),
    ],
)
def test_bad_grids_are_one_line_errors(tmp_path, text, match):
    """Unknown keys, bad types and bad values raise ConfigError naming the field."""
    with pytest.raises(ConfigError, match=match) as info:
        load_grid(_write(tmp_path, text))
    assert "\n" not in str(info.value)


def test_missing_grid_file():
    """A missing grid file is a clear error."""
    with pytest.raises(ConfigError, match="grid: file"):
        load_grid("does-not-exist.toml")


def test_shipped_grids_load(request):
    """Every grid file in grids/ parses into valid runs (the arms grid where the Menagerie arms load)."""
    from pathlib import Path

    from tests.conftest import arms_skip_reason

    files = sorted((Path(__file__).resolve().parents[1] / "grids").glob("*.toml"))
    assert files
    for path in files:
        if "menagerie:" in path.read_text():
            if arms_skip_reason():
                continue
            request.getfixturevalue("menagerie")
        name, specs = load_grid(path)
        assert name and specs


RT_BASE = '[base]\nt_end = 0.1\nt_changes = [0.05]\nlevels = "0,0;0.2,0.1"\n'
"""A 20-sample run, for the real-time keys."""


def _trace(tmp_path, n: int = 20) -> str:
    path = tmp_path / "times.txt"
    path.write_text("# compute times [us]\n" + "120\n" * n)
    return str(path)


def test_realtime_keys_set_the_scenario(tmp_path):
    """delay_source, compute_scale and delay_trace reach the scenario; a trace alone selects the trace mode,
    as --delay-trace does; a measured run is marked not deterministic."""
    trace = _trace(tmp_path)
    text = (
        RT_BASE + f'[sweep]\nalgo = ["ctc-pid"]\ndelay_source = ["fixed", "measured"]\n'
        f'[[runs]]\nalgo = "ctc-pid"\ndelay_trace = "{trace}"\ncompute_scale = 2\n'
    )
    _, specs = load_grid(_write(tmp_path, text))
    fixed, measured, traced = (s.scenario for s in specs)
    assert (fixed.delay_source, fixed.compute_scale, fixed.deterministic) == ("fixed", 1.0, True)
    assert (measured.delay_source, measured.deterministic) == ("measured", False)
    assert (traced.delay_source, traced.delay_trace, traced.compute_scale) == ("trace", trace, 2.0)
    assert traced.deterministic and len({s.run_id() for s in specs}) == 3


MEASURED = 'delay_source = "measured"\n'
SCALE_RANGE = r"compute_scale: must be a finite number in \(0, 1e\+06\]"


@pytest.mark.parametrize(
    "keys,match",
    [
        ('delay_source = "wall"', r"delay_source: must be one of fixed, measured, trace, got 'wall'"),
        ("delay_source = 1", r"delay_source must be str, got int 1"),
        ('delay_source = "trace"', r"delay_trace: the 'trace' mode needs a file of compute times \[us\]"),
        (MEASURED + "compute_scale = 0", SCALE_RANGE),
        (MEASURED + "compute_scale = 2e6", SCALE_RANGE),
        (MEASURED + 'compute_scale = "x2"', r"compute_scale must be float or int, got str"),
        ("compute_scale = 2", r"compute_scale: applies to a real-time mode .* delay_source 'fixed'"),
        (MEASURED + 'delay = "Tc"', r"delay: a real-time mode \(measured\) replaces the fixed"),
        (MEASURED + 'delay_trace = "TRACE"', r"delay_trace: given, but delay_source is 'measured'"),
        ('delay_trace = "MISSING"', r"delay_trace: cannot read .*missing.txt"),
        ('delay_trace = "SHORT"', r"delay_trace: .* has 3 compute times, the run needs 20 "),
        ("delay_trace = 5", r"delay_trace must be str, got int 5"),
    ],
)
def test_bad_realtime_keys_are_one_line_errors(tmp_path, keys, match):
    """Each bad real-time value is a ConfigError of one line naming the field and its valid values."""
    short = tmp_path / "short.txt"
    short.write_text("1\n2\n3\n")
    keys = (
        keys.replace("TRACE", _trace(tmp_path))
        .replace("MISSING", str(tmp_path / "missing.txt"))
        .replace("SHORT", str(short))
    )
    with pytest.raises(ConfigError, match=match) as info:
        load_grid(_write(tmp_path, RT_BASE + keys + '\n[sweep]\nalgo = ["ctc-pid"]\n'))
    assert "\n" not in str(info.value) and str(info.value).startswith("grid ")


def test_a_key_that_acts_in_some_runs_is_left_out_of_the_others(tmp_path):
    """A [base] key crossed with runs it does not act in (solver with MPC-NPLa, zu_time with Cf) is left
    out of those runs, whose ids are then those of the runs without it; a key that acts in no run, or a
    [[runs]] table's own key that does not act, is an error naming why."""
    from bench.runner import RunSpec
    from bench.scenarios import Scenario

    text = (
        '[base]\nsolver = "daqp"\nzu_time = 1.0\n'
        '[sweep]\nalgo = ["mpc-npln", "mpc-npla"]\ndist = ["Cf", "Cf+Zu"]\n'
    )
    _, specs = load_grid(_write(tmp_path, text))
    by = {(s.algo, s.scenario.dist): s for s in specs}
    assert dict(by["mpc-npln", "Cf"].options) == {"solver": "daqp"}
    assert dict(by["mpc-npla", "Cf"].options) == {}
    assert by["mpc-npla", "Cf"].run_id() == RunSpec.make("mpc-npla", Scenario()).run_id()
    assert by["mpc-npla", "Cf+Zu"].scenario.zu_time == 1.0 and by["mpc-npla", "Cf"].scenario.zu_time == 1.25
    with pytest.raises(ConfigError, match=r"^grid: solver: acts in no run of the grid \(MPC-NPLa solves"):
        load_grid(_write(tmp_path, '[base]\nsolver = "daqp"\n[sweep]\nalgo = ["mpc-npla"]\nNu = [1, 2]\n'))
    with pytest.raises(
        ConfigError, match=r"^grid runs\[1\]: zu_time: sets the Zu disturbance, but dist 'Cf'"
    ):
        load_grid(_write(tmp_path, '[[runs]]\nalgo = "ctc-pid"\n[[runs]]\nalgo = "ctc-pid"\nzu_time = 0.5\n'))


@pytest.mark.parametrize("name", ["../../x", "/tmp/x", "", " ", ".", "..", "a/b", "a\\\\b"])
def test_names_that_leave_the_results_folder_are_refused(tmp_path, name):
    """A grid name becomes results/NAME: a path separator, '.', '..' or an empty name is refused."""
    with pytest.raises(ConfigError, match="^grid: name: must be a plain folder name for results/NAME"):
        load_grid(_write(tmp_path, f'name = "{name}"\n[sweep]\nalgo = ["ctc-pid"]\n'))
    assert (
        load_grid(_write(tmp_path, 'name = "my..grid-2"\n[sweep]\nalgo = ["ctc-pid"]\n'))[0] == "my..grid-2"
    )
