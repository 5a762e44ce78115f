"""Tests of the study engines: the same rows on any number of pool or Dask workers; no row lost to a death."""

import importlib.util

import pytest

from bench.study.driver import run_study
from bench.study.engines import PoolEngine, VersionMismatch, check_versions, expected_versions
from bench.study.loop import run_item
from bench.study.spec import parse_study
from bench.study.store import read_table
from models.errors import ConfigError

# Engines here skip the project-source check (check_source=False): other work edits this checkout while
# the tests run, and a worker restarted after an edit would rightly refuse to go on.
HAS_DASK = importlib.util.find_spec("distributed") is not None
needs_dask = pytest.mark.skipif(not HAS_DASK, reason='dask is not installed: pip install -e ".[cluster]"')

STUDY = """
name = "engines"
algorithms = ["ctc-pid", "mpc-npla"]
[[scenarios]]
levels = [[0.0, 0.0], [0.3, 0.4]]
t_changes = [0.05]
t_move = 0.15
t_end = 0.7
[montecarlo]
samples = 3
seed = 5
combined = true
[montecarlo.model]
scale = { dist = "uniform", min = 0.8, max = 1.25 }
[montecarlo.measurement]
qd_sigma = { dist = "uniform", min = 0.0, max = 0.02 }
[montecarlo.pulses]
count = 2
amplitude = { dist = "uniform", min = 0.0, max = 0.1 }
[criteria]
settle_window = 0.05
"""
FRAGILE = STUDY.replace('["ctc-pid", "mpc-npla"]', '["fragile-ctc", "ctc-pid"]')


def _same(a, b):
    """Two lists of stable rows (fixture stable_rows) are equal; else the run id and differing columns."""
    assert [r["run_id"] for r in a] == [r["run_id"] for r in b]
    for x, y in zip(a, b, strict=True):
        diff = {k for k in x if x[k] != y[k]}
        assert not diff, (x["run_id"], diff)


def _run(study, out, engine, task_seconds=0.2, **kw):
    return run_study(study, out, engine, progress=False, task_seconds=task_seconds, **kw)


@pytest.fixture(scope="module")
def reference(tmp_path_factory, stable_rows):
    """The study's rows on a pool of one worker."""
    out = tmp_path_factory.mktemp("ref")
    outcome = _run(parse_study(STUDY), out, PoolEngine(1, check_source=False))
    assert outcome.complete and outcome.runs_this_session == parse_study(STUDY).n_runs
    return stable_rows(out)


def test_pool_of_two_gives_the_same_rows(reference, tmp_path, stable_rows):
    """Two pool workers give the rows of one worker, and of running each item in this process."""
    study = parse_study(STUDY)
    _run(study, tmp_path / "two", PoolEngine(2, check_source=False))
    _same(stable_rows(tmp_path / "two"), reference)
    _same(stable_rows([run_item(study, i) for i in study.items()]), reference)


@needs_dask
def test_dask_local_cluster_gives_the_same_rows(reference, tmp_path, stable_rows):
    """A Dask LocalCluster of two workers gives the pool's rows; provenance names the engine and workers."""
    from bench.study.dask_engine import DaskEngine
    from bench.study.store import read_provenance

    _run(parse_study(STUDY), tmp_path / "dask", DaskEngine(local=2, check_source=False))
    _same(stable_rows(tmp_path / "dask"), reference)
    session = read_provenance(tmp_path / "dask")["sessions"][-1]
    assert session["engine"] == "dask (local)" and len(session["workers"]) == 2
    assert session["address"].startswith("tcp://")


def _fragile_env(monkeypatch, tmp_path, mode):
    monkeypatch.setenv("STUDY_FRAGILE_MODE", mode)
    monkeypatch.setenv("STUDY_FRAGILE_MARKER", str(tmp_path / "killed"))
    import tests.study_fragile  # noqa: F401 - registers fragile-ctc in the driver


@pytest.fixture(scope="module")
def fragile_reference(tmp_path_factory, stable_rows):
    """The fragile study's rows when nothing is killed."""
    import tests.study_fragile  # noqa: F401

    out = tmp_path_factory.mktemp("fragile-ref")
    _run(parse_study(FRAGILE), out, PoolEngine(2, imports=("tests.study_fragile",), check_source=False))
    return stable_rows(out)


@needs_dask
def test_a_killed_dask_worker_loses_no_row(fragile_reference, tmp_path, monkeypatch, stable_rows):
    """A Dask worker killed mid-study (SIGKILL from inside a run): its task is retried, every row is there."""
    from bench.study.dask_engine import DaskEngine

    _fragile_env(monkeypatch, tmp_path, "once")
    out = tmp_path / "dask-killed"
    outcome = _run(
        parse_study(FRAGILE), out, DaskEngine(local=2, imports=("tests.study_fragile",), check_source=False)
    )
    assert (tmp_path / "killed").exists()  # a worker was killed
    assert outcome.complete
    _same(stable_rows(out), fragile_reference)


def test_a_killed_pool_worker_is_retried_then_its_runs_fail(
    fragile_reference, tmp_path, monkeypatch, stable_rows
):
    """Pool: a death is retried (rows equal); a task killing all workers becomes failed rows, others go on."""
    _fragile_env(monkeypatch, tmp_path, "once")
    _run(
        parse_study(FRAGILE),
        tmp_path / "once",
        PoolEngine(2, imports=("tests.study_fragile",), check_source=False),
    )
    assert (tmp_path / "killed").exists()
    _same(stable_rows(tmp_path / "once"), fragile_reference)

    study = parse_study(FRAGILE).with_samples(1)
    monkeypatch.setenv("STUDY_FRAGILE_MODE", "always")
    _run(
        study,
        tmp_path / "always",
        PoolEngine(2, imports=("tests.study_fragile",), max_retries=1, check_source=False),
        task_seconds=100,
    )
    rows = read_table(tmp_path / "always").to_pylist()
    assert len(rows) == study.n_runs
    for r in rows:
        if r["algo"] == "fragile-ctc":
            assert (
                r["status"] == "failed"
                and "worker lost: worker process died (killed by SIGKILL)" in r["reason"]
            )
        else:
            assert r["status"] == "ok"


def test_version_mismatch_is_an_error():
    """A worker with another numpy (or mujoco, or project source) than the driver is an error naming both."""
    expected = expected_versions()
    versions = dict(expected)
    assert [k for k, _ in expected] == ["eddm-bench", "mujoco", "numpy", "eddm-bench source"]
    check_versions({"w": versions}, expected)
    versions["eddm-bench source"] = "0123"
    with pytest.raises(VersionMismatch, match="worker w has eddm-bench source 0123, the driver"):
        check_versions({"w": versions}, expected)
    check_versions({"w": versions}, expected_versions(check_source=False))
    versions["numpy"] = "0.0.1"
    with pytest.raises(VersionMismatch, match="worker w has numpy 0.0.1, the driver"):
        check_versions({"w": versions}, expected_versions(check_source=False))
    engine = PoolEngine(1, check_source=False)
    engine.expected = tuple((k, "other" if k == "mujoco" else v) for k, v in expected)
    try:
        with pytest.raises(ConfigError, match="has mujoco .*, the driver other"):
            engine.start()
    finally:
        engine.close()


@needs_dask
def test_dask_engine_on_an_existing_scheduler(reference, tmp_path, stable_rows):
    """--address: a scheduler started elsewhere gives the same rows; the setup plugin reaches its workers."""
    import distributed

    from bench.study.dask_engine import DaskEngine

    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as cluster:
        engine = DaskEngine(address=cluster.scheduler_address, check_source=False)
        _run(parse_study(STUDY), tmp_path / "addr", engine)
        with distributed.Client(cluster) as client:
            pinned = client.run(lambda: __import__("os").environ.get("OMP_NUM_THREADS"))
    assert set(pinned.values()) == {"1"}
    _same(stable_rows(tmp_path / "addr"), reference)


@pytest.mark.skipif(
    importlib.util.find_spec("dask_jobqueue") is None, reason="dask-jobqueue is not installed"
)
def test_slurm_job_script_from_the_cluster_table():
    """--slurm-jobs: the [cluster] table becomes SLURMCluster options; jobs pin threads (no SLURM needed)."""
    from bench.study.dask_engine import slurm_cluster

    cluster = slurm_cluster({"queue": "short", "walltime": "00:30:00"})
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    assert "#SBATCH -p short" in script and "export OMP_NUM_THREADS=1" in script and "00:30:00" in script
    with pytest.raises(ConfigError, match="cluster: "):
        slurm_cluster({"no_such_option": 1})


HUNG = """
name = "hung"
algorithms = ["hang-ctc", "ctc-pid"]
[[scenarios]]
levels = [[0.0, 0.0], [0.3, 0.4]]
t_changes = [0.05]
t_move = 0.15
t_end = 0.7
[montecarlo]
samples = 2
seed = 5
[montecarlo.measurement]
qd_sigma = { dist = "uniform", min = 0.0, max = 0.02 }
"""


def test_a_hung_run_in_a_study_times_out_and_its_task_goes_on(tmp_path, stable_rows):
    """Pool: a run whose step never returns is a failed row 'timed out after 2 s', its worker replaced;
    the other runs of its task and of the study are done, with the rows of a study without it."""
    import tests.misbehaving  # noqa: F401 - registers hang-ctc in the driver (the workers: --import)

    study = parse_study(HUNG)
    engine = PoolEngine(1, imports=("tests.misbehaving",), check_source=False, run_timeout=2.0)
    outcome = _run(study, tmp_path / "hung", engine, task_seconds=100)
    assert outcome.complete
    rows = read_table(tmp_path / "hung").to_pylist()
    assert len(rows) == study.n_runs == 6
    hung = [r for r in rows if r["algo"] == "hang-ctc"]
    assert len(hung) == 3
    assert all(r["status"] == "failed" and r["reason"].startswith("timed out after 2 s") for r in hung)
    _run(parse_study(HUNG.replace('"hang-ctc", ', "")), tmp_path / "plain", PoolEngine(1, check_source=False))
    ours = [r for r in stable_rows(tmp_path / "hung") if r["algo"] == "ctc-pid"]
    assert ours == stable_rows(tmp_path / "plain")


def test_the_worker_and_engine_modules_import_no_cycle():
    """The supervisor, the sweep, the folder lock and the study's engines, tasks, driver and store import
    each other (at any depth, also inside functions) without a cycle."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    files = [*sorted((root / "bench" / "workers").glob("*.py")), root / "bench" / "sweep.py"]
    files += [root / "bench" / "folder_lock.py"]
    study = ("engines", "dask_engine", "tasks", "driver", "store")
    files += [root / "bench" / "study" / f"{m}.py" for m in study]
    name = {f: ".".join(f.relative_to(root).with_suffix("").parts).removesuffix(".__init__") for f in files}
    ours = set(name.values())
    graph = {
        name[f]: {
            n.module
            for n in ast.walk(ast.parse(f.read_text()))
            if isinstance(n, ast.ImportFrom) and n.module in ours and n.module != name[f]
        }
        for f in files
    }
    state: dict[str, int] = {}

    def visit(m: str, path: tuple[str, ...]) -> None:
        assert state.get(m) != 1, f"import cycle: {' -> '.join((*path, m))}"
        if state.get(m) == 2:
            return
        state[m] = 1
        for dep in sorted(graph[m]):
            visit(dep, (*path, m))
        state[m] = 2

    for m in sorted(graph):
        visit(m, ())
    assert graph["bench.study.dask_engine"] == {"bench.study.tasks", "bench.workers"}
