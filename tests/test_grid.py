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
