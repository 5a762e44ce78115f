"""Everything specific to the paper: presets, its Tables 1-5 as data and the run behind every cell.

``presets`` (levels, horizons, the disturbance names) is imported by the generic scenario module;
``cells`` (the tables and their runs) is loaded lazily on first use, so that importing the
presets does not import the runner.
"""

from __future__ import annotations

from typing import Any

_CELLS = ("ALGO_NAMES", "PAPER_PLANTS", "SIDE_BY_SIDE", "TABLES_PATH", "Cell", "paper_cells", "paper_grid", "paper_tables")

__all__ = list(_CELLS)


def __getattr__(name: str) -> Any:
    if name in _CELLS:
        from bench.paper import cells

        return getattr(cells, name)
    raise AttributeError(f"module 'bench.paper' has no attribute {name!r}")
