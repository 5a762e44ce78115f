"""Tests of study files and sampling: strict one-line errors, seeded draws, lazy generation of big studies."""

import time

import numpy as np
import pytest

from bench.study.perturbations import Perturbations
from bench.study.spec import parse_study
from models.errors import ConfigError
from models.robots import load_robot

BASE = """
name = "t"
algorithms = ["ctc-pid", "mpc-npla"]
[[scenarios]]
levels = [[0.0, 0.0], [0.3, 0.4]]
t_changes = [0.05]
t_move = 0.2
t_end = 0.75
[montecarlo]
samples = 3
seed = 11
combined = true
[montecarlo.model]
scale = { dist = "lognormal", median = 1.0, sigma = 0.1, min = 0.7, max = 1.4 }
[montecarlo.delay]
delay = { dist = "uniform", min = 0.0, max = 0.004 }
[criteria]
settle_window = 0.1
max_error = 0.02
"""


def test_counts_ids_and_order():
    """Runs = bases x (1 + samples x classes); ids are unique, nominal first, then sample by sample."""
    st = parse_study(BASE)
    assert st.classes == ("model", "delay", "combined")
    items = list(st.items())
    assert len(items) == st.n_runs == 2 * (1 + 3 * 3)
    ids = [st.run_id(i) for i in items]
    assert len(set(ids)) == len(ids)
    assert [i.cls for i in items[:2]] == ["nominal", "nominal"]
    assert [i.index for i in items[2:]] == sorted(i.index for i in items[2:])
    assert st.item_of(ids[5]) == items[5]
    done = set(ids[:7])
    assert list(st.items(done)) == items[7:]


def test_identity_ignores_samples_and_threshold_only():
    """More samples or another max_error keep the identity (resumable); a new seed or distribution not."""
    st = parse_study(BASE)
    assert st.with_samples(50).identity() == st.identity()
    assert parse_study(BASE.replace("max_error = 0.02", "max_error = 0.05")).identity() == st.identity()
    assert parse_study(BASE.replace("seed = 11", "seed = 12")).identity() != st.identity()
    assert parse_study(BASE.replace("max = 0.004", "max = 0.005")).identity() != st.identity()


def test_draws_depend_only_on_seed_index_and_name():
    """A sample's values depend on (seed, index, class.kind) only, not on other kinds or the draw order."""
    eddm = load_robot("eddm")
    a = parse_study(BASE).perturbations
    b = Perturbations.parse(
        {"model": {"scale": {"dist": "lognormal", "median": 1.0, "sigma": 0.1, "min": 0.7, "max": 1.4}}}
    )
    later = a.draw("model", 2, 11, eddm)
    a.draw("delay", 0, 11, eddm)
    assert a.draw("model", 2, 11, eddm).flat == later.flat == b.draw("model", 2, 11, eddm).flat
    assert a.draw("model", 1, 11, eddm).flat != later.flat
    assert a.draw("model", 2, 12, eddm).flat != later.flat
    assert a.draw("combined", 2, 11, eddm).flat["model.p1"] != later.flat["model.p1"]  # its own stream
    values = np.array([list(a.draw("model", i, 11, eddm).flat.values()) for i in range(300)])
    assert values.min() >= 0.7 and values.max() <= 1.4
    assert abs(np.median(values) - 1.0) < 0.03


def test_a_large_study_starts_at_once():
    """A 10^5-run study is parsed and its first task generated in well under 10 s (nothing materialised)."""
    big = BASE.replace("samples = 3", "samples = 20000")
    t0 = time.perf_counter()
    st = parse_study(big)
    first = next(iter(st.items()))
    from bench.study.driver import Batcher

    task = next(iter(Batcher(st, set())))
    assert st.n_runs > 100_000
    assert first.cls == "nominal" and task.items
    assert time.perf_counter() - t0 < 5.0


@pytest.mark.parametrize(
    "change,message",
    [
        (
            ("samples = 3", "samples = 0"),
            "montecarlo.samples: must be a whole number in [1, 10000000], got 0",
        ),
        (("seed = 11", 'seed = "x"'), "montecarlo.seed: must be a whole number"),
        (
            ("[montecarlo.delay]", "[montecarlo.wobble]"),
            "montecarlo.wobble: unknown key; valid: samples, seed",
        ),
        (
            ("delay = { dist", "dleay = { dist"),
            "montecarlo.delay.dleay: unknown parameter of delay; valid: delay, jitter",
        ),
        (
            ('dist = "uniform"', 'dist = "cauchy"'),
            "montecarlo.delay.delay.dist: must be one of uniform, normal, lognormal",
        ),
        (
            ("min = 0.0, max = 0.004", "min = 0.01, max = 0.004"),
            "montecarlo.delay.delay: min 0.01 must be <= max 0.004",
        ),
        (
            ("min = 0.0, max = 0.004", "min = -1.0, max = 0.004"),
            "montecarlo.delay.delay: min -1 is outside the valid range [0, 10] [s]",
        ),
        (
            (
                "median = 1.0, sigma = 0.1, min = 0.7, max = 1.4",
                "median = 1.0, sigma = 0.1, min = 3.0, max = 4.0",
            ),
            "holds almost none",
        ),
        (
            (
                'delay = { dist = "uniform", min = 0.0, max = 0.004 }',
                'delay = { dist = "normal", mean = 0.001, std = 0.001 }',
            ),
            "needs min",
        ),
        (
            ("max_error = 0.02", "max_error = -1"),
            "criteria.max_error: must be a number in (0, 100] [rad], got -1",
        ),
        (
            ("max_error = 0.02", "max_err = 0.02"),
            "criteria.max_err: unknown key; valid: max_error, settle_window",
        ),
        (
            ('name = "t"', 'name = "t"\nrobot = "eddm"'),
            "robot: unknown top-level key of a study; valid: name, robots",
        ),
        (
            ('algorithms = ["ctc-pid", "mpc-npla"]', 'algorithms = ["ctc-pdi"]'),
            "algorithms: unknown algorithm 'ctc-pdi'",
        ),
        (("t_end = 0.75", "t_end = 0.75\nNu = 2"), "scenarios[0]: Nu: unknown key for ctc-pid"),
        (("scale = {", "p6 = {"), "montecarlo.model.p6: unknown parameter of model; valid: scale, p1"),
        (
            ("t_end = 0.75", "t_end = 0.75\ndist = 'payload:1'\n[montecarlo.payload]\nmass = 1.0"),
            "already carries a payload",
        ),
        (("samples = 3", "samples = 3\nsamples = 4"), "is not valid TOML"),
        (
            ("t_end = 0.75", 't_end = 0.75\ndelay_source = "measured"'),
            "scenarios[0]: delay_source: a study takes the fixed delay only, got 'measured'",
        ),
    ],
)
def test_bad_study_files_give_one_line_errors(change, message):
    """Every bad key or value is a one-line ConfigError that names the key and its valid range."""
    old, new = change
    assert old in BASE
    with pytest.raises(ConfigError) as info:
        parse_study(BASE.replace(old, new, 1))
    text = str(info.value)
    assert message in text, text
    assert "\n" not in text


def test_arm_only_parameters_are_refused_on_the_eddm():
    """model.mass (per body of an MJCF arm) on the EDDM is an error naming both."""
    text = BASE.replace("scale = {", "mass = {")
    with pytest.raises(ConfigError, match="montecarlo.model.mass: applies to MJCF arms only, not to eddm"):
        parse_study(text)


def test_shipped_studies_parse(menagerie):
    """Both shipped studies are valid, with at least 2000 samples for the EDDM one."""
    from pathlib import Path

    from bench.study.spec import load_study

    root = Path(__file__).resolve().parents[1] / "studies"
    eddm = load_study(root / "eddm_robustness.toml")
    assert eddm.samples * len(eddm.classes) >= 2000 and len(eddm.bases) == 5
    arms = load_study(root / "arms_robustness.toml")
    assert {s.scenario.robot.split("/")[0] for s in arms.bases} >= {"menagerie:franka_emika_panda"}
    assert arms.sample_columns()
