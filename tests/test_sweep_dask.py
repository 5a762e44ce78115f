"""`sweep --engine dask`: the paper's runs on a Dask LocalCluster give the rows of the local sweep."""

from __future__ import annotations

import pytest

from bench.results import NONDETERMINISTIC
from bench.runner import RunSpec
from bench.scenarios import Scenario
from bench.sweep import sweep


def _specs() -> list[RunSpec]:
    sc = Scenario(dist="Cf+Zu", t_end=0.6, t_changes=(0.05,), levels=((0, 0), (0.2, 0.3)), zu_time=0.3)
    return [RunSpec.make(a, sc) for a in ("mpc-npln", "mpc-npla", "ctc-pid")]


def test_dask_engine_rows_equal_the_local_sweep(tmp_path):
    """The same specs on a 2-worker LocalCluster and in this process give equal rows (timing columns aside)."""
    pytest.importorskip("distributed", reason="the Dask engine needs the 'cluster' extra: pip install -e '.[cluster]'")
    from bench.study.engines import make_engine

    local = sweep(_specs(), tmp_path / "local", grid="t", jobs=1, progress=False)
    engine = make_engine("dask", local=2, check_source=False)
    engine.start()
    try:
        remote = sweep(_specs(), tmp_path / "dask", grid="t", progress=False, engine=engine)
    finally:
        engine.close()
    strip = lambda rows: [{k: v for k, v in r.items() if k not in NONDETERMINISTIC} for r in rows]  # noqa: E731
    assert strip(remote) == strip(local)
