"""A sweep's runs in ONE .rrd file: a recording per run and an overview, merged by ``rerun rrd merge``."""

from __future__ import annotations

import math
import shutil
import subprocess
import tempfile
import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.rerun.layout import overview_blueprint
from bench.rerun.recording import log_run
from bench.rerun.sdk import SWEEP_APP_ID, app_id, indexes, logged_samples, rerun_module, viewer_cli
from models.errors import EddmError

if TYPE_CHECKING:
    import rerun as rr

    from bench.runner import RunResult


def merge_rrd(parts: Iterable[str | Path], out: str | Path) -> Path:
    """Merge .rrd files into one file holding all their recordings and blueprints.

    rerun-sdk 0.41 writes one store per stream and ends each file with a footer (a manifest of
    its chunks), so plain concatenation makes a file that the footer-based readers
    (``rr.chunk.RrdReader``, ``rerun rrd verify``) reject, and files written without footers
    cannot be concatenated either; ``rerun rrd merge`` (the CLI shipped with the SDK) writes one
    valid file with every store.
    """
    parts = [str(p) for p in parts]
    out = Path(out)
    tmp = out.with_name(out.name + ".merging")
    cmd = [*viewer_cli(), "rrd", "merge", "--output", str(tmp), *parts]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0 or not tmp.is_file():
        tmp.unlink(missing_ok=True)
        tail = "\n".join(proc.stderr.strip().splitlines()[-5:])
        raise EddmError(f"rrd: merging {len(parts)} recordings into {out} failed (rerun rrd merge): {tail}")
    tmp.replace(out)
    return out


class SweepRecorder:
    """Collects every run of a sweep into ONE .rrd file, one recording per run.

    Each added run is written as its own recording (recording id = run id, name = the run label)
    to a part file in a hidden folder beside ``path``; :meth:`close` merges the parts into
    ``path`` (see :func:`merge_rrd`) and removes the folder. The file also holds an overview
    recording (application ``eddm-bench-sweep``) where q, e and u of every run are series on
    ``overlay/<quantity>/<run id>`` (quantity q{j}, e{j}, u{j} for every joint j), named by the
    label, so runs can be overlaid in one plot; the per-run recordings are flipped between in the
    viewer's recording list. Each arm's first run carries that arm's default blueprint.

    Use as ``rec = SweepRecorder(path); rec.add(result) ...; rec.close()`` or as a context manager.
    """

    def __init__(self, path: str | Path, overview: bool = True) -> None:
        rr = rerun_module()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._parts_dir = Path(
            tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".parts", dir=self.path.parent)
        )
        self._parts: list[Path] = []
        self._rows: list[tuple[str, str, str, float]] = []
        self._closed = False
        self._overview: Any = None
        if overview:
            rec = rr.RecordingStream(SWEEP_APP_ID, recording_id=f"sweep-{uuid.uuid4().hex[:12]}")
            rec.save(str(self._parts_dir / "overview.rrd"))  # its blueprint at close, for the most joints
            self._overview = rec
        self._apps: set[str] = set()
        self._n_joints = 0

    @property
    def runs(self) -> int:
        """How many runs have been added."""
        return len(self._parts)

    def add(self, result: RunResult) -> None:
        """Write one finished run as its own recording (and into the overview)."""
        if self._closed:
            raise EddmError(f"rrd: SweepRecorder for {self.path} is closed; make a new one")
        part = self._parts_dir / f"{len(self._parts):05d}-{result.spec.run_id()}.rrd"
        app = app_id(result.spec.scenario.robot)
        log_run(result, rrd=part, send_blueprint=app not in self._apps)
        self._apps.add(app)
        self._n_joints = max(self._n_joints, result.n_joints)
        self._parts.append(part)
        spec = result.spec
        self._rows.append(
            (spec.label(), spec.run_id(), result.status, float(result.metrics.get("ise", math.nan)))
        )
        if self._overview is not None:
            _send_overlay(self._overview, result)

    def close(self) -> Path:
        """Merge everything into ``path`` and remove the part files; returns ``path``."""
        if self._closed:
            return self.path
        self._closed = True
        parts = list(self._parts)
        if self._overview is not None:
            rr = rerun_module()
            rec = self._overview
            rec.send_blueprint(overview_blueprint(self._n_joints or 2), make_active=True, make_default=True)
            rec.send_recording_name(f"sweep overview ({len(self._parts)} runs)")
            lines = ["| run | status | ISE | run id |", "|---|---|---|---|"]
            lines += [
                f"| {label.replace('|', '/')} | {status} | {ise:.6g} | {rid} |"
                for label, rid, status, ise in self._rows
            ]
            rec.log(
                "summary", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True
            )
            rec.flush()
            rec.disconnect()
            parts.insert(0, self._parts_dir / "overview.rrd")
        try:
            if parts:
                merge_rrd(parts, self.path)
        finally:
            shutil.rmtree(self._parts_dir, ignore_errors=True)
        return self.path

    def __enter__(self) -> SweepRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _send_overlay(rec: rr.RecordingStream, result: RunResult) -> None:
    """q, e and u of one run on ``overlay/<quantity>/<run id>``, named by its label."""
    rr = rerun_module()
    rid, label = result.spec.run_id(), result.spec.label()
    n_x, n_u = logged_samples(result)
    q, q_ref = result.q[:n_x], result.q_ref[:n_x]
    series = {}
    for i in range(result.n_joints):
        j = i + 1
        series[f"q{j}"] = (q[:, i], n_x, "Linear")
        series[f"e{j}"] = (q_ref[:, i] - q[:, i], n_x, "Linear")
        series[f"u{j}"] = (result.u[:n_u, i], n_u, "StepAfter")
    for name, (values, n, interp) in series.items():
        path = f"overlay/{name}/{rid}"
        rec.log(path, rr.SeriesLines(names=[label], interpolation_mode=interp), static=True)
        rec.send_columns(path, indexes=indexes(rr, result.t[:n]), columns=rr.Scalars.columns(scalars=values))
