"""Readers of .rrd files and the runs' settings shared by the bench.rerun tests (tests/test_rerun_*.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from bench.scenarios import Scenario

SHORT = Scenario(
    levels=((0.0, 0.0), (0.3, 0.4)), t_changes=(0.05,), t_move=0.2, t_end=0.3, dist="Cf+Zu", zu_time=0.2
)
"""A 0.3 s EDDM run with a move and the Zu step inside it."""
ALGOS = ("ctc-pid", "mpc-npla")
PANDA = "menagerie:franka_emika_panda"
PANDA_ALGOS = ("ctc-pid", "mpc-npln")


def chunks(reader, store) -> dict[str, list]:
    """The chunks of a store by entity path."""
    by_path: dict[str, list] = {}
    for chunk in reader.stream(store=store):
        by_path.setdefault(chunk.entity_path, []).append(chunk)
    return by_path


def recording(path: Path) -> dict[str, list]:
    """The chunks by entity path of the only recording in ``path``."""
    reader = rr.chunk.RrdReader(path)
    (store,) = reader.recordings()
    return chunks(reader, store)


def temporal(chunk_list: list, component: str) -> tuple[np.ndarray, np.ndarray, list]:
    """(step, sim_time [ns], values) of one component over all temporal chunks, sorted by step."""
    steps, times, values = [], [], []
    for chunk in chunk_list:
        if chunk.is_static:
            continue
        rb = chunk.to_record_batch()
        if component not in rb.schema.names:
            continue
        steps += rb.column("step").to_pylist()
        times += rb.column("sim_time").cast("int64").to_pylist()
        values += rb.column(component).to_pylist()
    order = np.argsort(steps, kind="stable")
    return np.asarray(steps)[order], np.asarray(times)[order], [values[i] for i in order]


def scalars(chunk_list: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(step, sim_time [ns], value) of a Scalars entity."""
    steps, times, values = temporal(chunk_list, "Scalars:scalars")
    return steps, times, np.array([v[0] for v in values])


def static(chunk_list: list, component: str) -> list:
    """The static values of one component."""
    out = []
    for chunk in chunk_list:
        rb = chunk.to_record_batch()
        if chunk.is_static and component in rb.schema.names:
            out += rb.column(component).to_pylist()
    return out


def blueprint_views(path: Path, application_id: str | None = None) -> list[dict]:
    """The views of a file's blueprint: class, name, origin and their properties (legend, y range)."""
    reader = rr.chunk.RrdReader(path)
    stores = [b for b in reader.blueprints() if application_id in (None, b.application_id)]
    assert len(stores) == 1, [b.application_id for b in reader.blueprints()]
    fields: dict[str, dict] = {}
    for chunk in reader.stream(store=stores[0]):
        rb = chunk.to_record_batch()
        for name in rb.schema.names:
            if ":" in name and not name.startswith("rerun."):
                fields.setdefault(chunk.entity_path, {})[name] = rb.column(name).to_pylist()[-1]
    views = []
    for path_, f in fields.items():
        if not (path_.startswith("/view/") and path_.count("/") == 2):
            continue
        props = {k: v for p, more in fields.items() if p.startswith(path_ + "/") for k, v in more.items()}
        views.append(
            {
                "class": f["ViewBlueprint:class_identifier"][0],
                "name": (f.get("ViewBlueprint:display_name") or [""])[0],
                "origin": f["ViewBlueprint:space_origin"][0],
                "legend_visible": (props.get("PlotLegend:visible") or [None])[0],
                "y_range": (props.get("ScalarAxis:range") or [None])[0],
            }
        )
    return views
