"""The kernels a command's runs use, compiled (or loaded) once in the command's own process, before any run.

The first command on a fresh checkout compiles the numba kernels (numba's disk cache keeps them for
later runs). :func:`prepare` builds one controller of each kind the runs use, so that their kernels
compile here, once, and not in every worker; sweep workers forked afterwards inherit them. When the
cache does not hold them yet it says so at once, and every 10 s while it lasts, on stderr.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import TextIO

from bench.runner import RunSpec

TICK = 10.0
"""Seconds between the lines that say the compilation goes on."""


def kernels_cached() -> bool:
    """Whether numba's disk cache holds compiled kernels of this checkout (index files beside its kernel
    sources, or in NUMBA_CACHE_DIR), with their sources unchanged since."""
    import os

    from models.fast import KERNEL_SOURCES, _purge_stale_cache

    _purge_stale_cache()
    custom = os.environ.get("NUMBA_CACHE_DIR")
    if custom:
        return any(Path(custom).rglob("*.nbi"))
    root = Path(__file__).resolve().parents[1]
    return all(any((root / folder / "__pycache__").glob("*.nbi")) for folder in ("controllers/mpc", "models/fast"))


def _kinds(specs: Iterable[RunSpec]) -> list[RunSpec]:
    """One spec per kind of compiled code: its algorithm, the EDDM or another arm, the plant, the kernel."""
    seen: dict[tuple, RunSpec] = {}
    for spec in specs:
        sc = spec.scenario
        key = (spec.algo, sc.robot == "eddm", sc.plant, dict(spec.options).get("kernel"))
        seen.setdefault(key, spec)
    return list(seen.values())


def prepare(specs: Iterable[RunSpec], stream: TextIO | None = None) -> float:
    """Build one controller (and plant) of each kind among ``specs`` so that their kernels are compiled or
    loaded in this process; returns the seconds it took. A run that cannot be built is left for the run
    itself to report."""
    from models.fast import AVAILABLE

    if not AVAILABLE:
        return 0.0
    stream = sys.stderr if stream is None else stream
    cold = not kernels_cached()
    t0 = time.perf_counter()
    done = threading.Event()
    ticker = None
    if cold:
        stream.write(
            "compiling the numba kernels for this machine, once (about a minute on 2 cores); "
            "later runs load them from the cache\n"
        )
        stream.flush()

        def tick() -> None:
            while not done.wait(TICK):
                stream.write(f"  ... compiling, {time.perf_counter() - t0:.0f} s\n")
                stream.flush()

        ticker = threading.Thread(target=tick, daemon=True)
        ticker.start()
    try:
        for spec in _kinds(specs):
            _build(spec)
    finally:
        done.set()
        if ticker is not None:
            ticker.join()
    seconds = time.perf_counter() - t0
    if cold:
        stream.write(f"kernels ready ({seconds:.0f} s)\n")
        stream.flush()
    return seconds


def _build(spec: RunSpec) -> None:
    """The controller and plant of ``spec``, built and dropped (their constructors warm their kernels)."""
    from controllers.registry import make_controller
    from models.errors import EddmError

    sc = spec.scenario
    try:
        ctx = spec.context()
        make_controller(spec.algo, sc.Tc, spec.controller_options(), ctx.robot)
        if sc.plant == "euler" and sc.robot == "eddm":
            from models.fast import warm_up

            warm_up(("eddm",))
    except (EddmError, ImportError):
        return
