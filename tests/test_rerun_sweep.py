"""Tests of bench/rerun/sweep.py: one file holds every run of a sweep as its own recording and an overview."""

from __future__ import annotations

import numpy as np
import rerun as rr

from bench.rerun import SweepRecorder
from tests.rerun_read import chunks, scalars, static

pytest_plugins = ("tests.rerun_runs",)  # the fixtures results, files and panda


def test_sweep_file_has_one_recording_per_run(results, files):
    """A sweep file holds each run as its own recording (id = run id, name = label) plus an overview."""
    reader = rr.chunk.RrdReader(files["sweep"])
    runs = [s for s in reader.recordings() if s.application_id == "eddm-bench"]
    overview = [s for s in reader.recordings() if s.application_id == "eddm-bench-sweep"]
    assert sorted(s.recording_id for s in runs) == sorted(r.spec.run_id() for r in results.values())
    assert len(overview) == 1
    by_id = {r.spec.run_id(): r for r in results.values()}
    names = set()
    for store in runs:
        res = by_id[store.recording_id]
        by_path = chunks(reader, store)
        names.add(static(by_path["/__properties"], "RecordingInfo:name")[0][0])
        _, _, q2 = scalars(by_path["/position/q2"])
        np.testing.assert_array_equal(q2, res.q[:, 1])
    assert names == {r.spec.label() for r in results.values()}
    ov = chunks(reader, overview[0])
    for res in results.values():
        _, _, e2 = scalars(ov[f"/overlay/e2/{res.spec.run_id()}"])
        np.testing.assert_array_equal(e2, res.q_ref[:, 1] - res.q[:, 1])
        assert static(ov[f"/overlay/e2/{res.spec.run_id()}"], "SeriesLines:names") == [[res.spec.label()]]
    assert {b.application_id for b in reader.blueprints()} == {"eddm-bench", "eddm-bench-sweep"}
    assert [p.name for p in files["sweep"].parent.iterdir() if p.name.endswith(".parts")] == []


def test_sweep_of_two_arms_has_a_blueprint_per_arm(results, panda, tmp_path):
    """A sweep of the EDDM and the Panda writes each arm's blueprint once and overlays all 7 Panda joints."""
    eddm, (arm, _) = results["ctc-pid"], panda["ctc-pid"]
    path = tmp_path / "two.rrd"
    with SweepRecorder(path) as rec:
        rec.add(eddm)
        rec.add(arm)
    reader = rr.chunk.RrdReader(path)
    apps = sorted(b.application_id for b in reader.blueprints())
    assert apps == ["eddm-bench", "eddm-bench-franka_emika_panda", "eddm-bench-sweep"]
    (overview,) = [s for s in reader.recordings() if s.application_id == "eddm-bench-sweep"]
    ov = chunks(reader, overview)
    _, _, u7 = scalars(ov[f"/overlay/u7/{arm.spec.run_id()}"])
    np.testing.assert_array_equal(u7, arm.u[:, 6])
    assert f"/overlay/q3/{eddm.spec.run_id()}" not in ov
