"""The paper grid's wall time, against another checkout of this project side by side (``bench perf --grid``)."""

from __future__ import annotations

from typing import Any

from models.errors import ConfigError

def grid_wall_time(jobs: int = 2, repeats: int = 1, baseline: str | None = None) -> dict[str, Any]:
    """Wall time of the paper grid (MuJoCo plant, ``jobs`` workers) in this process, the lowest of
    ``repeats`` sweeps [s] (``compiled_s``), and, with ``baseline``, this tree and another side by side.

    ``baseline``: the folder of another checkout of this project (e.g. a ``git worktree`` of an
    older commit). Then this tree and that one are timed side by side: after one untimed
    sweep in each, ``repeats`` times each, alternating which goes first, each sweep in a fresh
    interpreter of this Python with the tree first on ``sys.path`` (and its working folder),
    timing the ``sweep()`` call alone (after the imports, the worker start-up included). Added
    keys: ``baseline_s`` and ``current_s`` (medians [s]), ``baseline_ratio`` (current /
    baseline), ``baseline_all`` and ``current_all`` (every time) and the 1-minute loads seen
    after each (``load_1min``). A sweep that fails, or a tree that imports another tree's code,
    raises ConfigError.
    """
    import json
    import os
    import statistics
    import subprocess
    import sys
    import tempfile
    import time
    from pathlib import Path

    from bench.paper import paper_grid
    from bench.sweep import sweep

    specs = paper_grid("mujoco")
    walls: list[float] = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            sweep(specs, Path(tmp), grid="perf", jobs=jobs, progress=False)
            walls.append(time.perf_counter() - t0)
    out: dict[str, Any] = {"runs": len(specs), "jobs": jobs, "compiled_s": min(walls), "all": walls}
    if baseline is None:
        return out

    # One sweep of the tree on sys.path, in a fresh interpreter: what `bench sweep` costs there
    # after its imports. The same text runs in both trees (their sweep() and paper_grid() agree).
    child = (
        "import json, sys, tempfile, time\n"
        "from pathlib import Path\n"
        "import bench\n"
        "from bench.paper import paper_grid\n"
        "from bench.sweep import sweep\n"
        "specs = paper_grid('mujoco')\n"
        "with tempfile.TemporaryDirectory() as tmp:\n"
        "    t0 = time.perf_counter()\n"
        f"    rows = sweep(specs, Path(tmp), grid='perf', jobs={int(jobs)}, progress=False)\n"
        "    wall = time.perf_counter() - t0\n"
        "bad = sum(r['status'] == 'failed' for r in rows)\n"
        "print(json.dumps({'file': bench.__file__, 'wall': wall, 'rows': len(rows), 'failed': bad}))\n"
    )
    trees = {"baseline": Path(baseline).resolve(), "current": Path(__file__).resolve().parents[2]}
    if not (trees["baseline"] / "bench" / "__init__.py").is_file():
        raise ConfigError(f"baseline: {baseline} is not a checkout of this project (no bench/__init__.py)")
    timed: dict[str, list[float]] = {name: [] for name in trees}
    loads: list[float] = []
    for r in range(-1, repeats):  # r = -1: one untimed sweep each (fills numba's and Python's caches)
        for name in list(trees) if r % 2 == 0 else list(trees)[::-1]:
            tree = trees[name]
            env = dict(os.environ, PYTHONPATH=str(tree))
            proc = subprocess.run(
                [sys.executable, "-c", child], cwd=tree, env=env, capture_output=True, text=True
            )
            try:
                doc = json.loads(proc.stdout.strip().splitlines()[-1])
            except (IndexError, ValueError):
                tail = " ".join(proc.stderr.strip().splitlines()[-1:])
                raise ConfigError(f"baseline: the sweep in {tree} did not finish: {tail}") from None
            if not Path(doc["file"]).resolve().is_relative_to(tree):
                raise ConfigError(f"baseline: the sweep run in {tree} imported {doc['file']}")
            if doc["failed"] or doc["rows"] != len({s.run_id() for s in specs}):
                what = f"{doc['rows']} rows, {doc['failed']} failed"
                raise ConfigError(f"baseline: the sweep in {tree} gave {what}, not every run ok")
            if r >= 0:
                timed[name].append(float(doc["wall"]))
                loads.append(os.getloadavg()[0])
    base, cur = statistics.median(timed["baseline"]), statistics.median(timed["current"])
    out.update(
        baseline=str(trees["baseline"]),
        baseline_s=base,
        current_s=cur,
        baseline_ratio=cur / base,
        baseline_all=timed["baseline"],
        current_all=timed["current"],
        load_1min=loads,
    )
    return out

