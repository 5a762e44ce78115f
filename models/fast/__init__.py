"""Compiled kernels (numba) of the hot paths, each tested equal to its readable Python reference.

The one import point of numba. The readable implementations stay where they are
(:mod:`models.eddm.analytic`, :mod:`models.robot`, :mod:`controllers.mpc`, :mod:`controllers.qp`,
:mod:`controllers.ctc`) and remain selectable (``kernel = "python"`` in the controllers'
configs); the kernels here compute the same equations in the same order of operations, so that
scalar results are bit-identical and matrix results equal to 1e-12 (``tests/test_fast_*.py``).

- :mod:`models.fast.eddm`: the EDDM's Euler model (3), free trajectory (13), Jacobians (20),
  rollout with sensitivities and the paper's Euler plant, plus :class:`~models.fast.eddm.CompiledEddmModel`
  (the same :class:`models.robot.EulerModel` interface);
- :mod:`models.fast.chain`: the articulated-body algorithm of a serial chain of hinges, read from
  a Pinocchio model (the Menagerie arms' free trajectory and rollouts), and
  :mod:`models.fast.chain_derivatives`: its analytic derivatives (the linearisation (19)-(20) and
  MPC-NO's exact sensitivities);
- :mod:`models.fast.linalg`, :mod:`models.fast.qp`: small dense linear algebra, the QP polish and
  answer check, and a Goldfarb-Idnani dual active-set QP solver;
- :mod:`models.fast.mpc`: the MPC's step response (29), condensed QP (23) and the fused
  per-sample kernels of MPC-NPLa, MPC-NPLn and MPC-NO;
- :mod:`models.fast.ctc`: the CTC-PID law (40) of a two-joint arm.

Kernels are compiled on first use and cached on disk (numba's ``cache=True``: ``__pycache__``
beside these files, or ``NUMBA_CACHE_DIR``); :func:`warm_up` compiles (or loads) them all and
reports the time it took, which the benchmarks keep out of the per-step figures. No kernel
allocates on the per-sample path except the small result arrays, and none calls BLAS: the
loops are written out, so results do not depend on memory alignment or thread count.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any

from models.errors import ConfigError

try:  # the one optional-dependency import point of numba
    import numba as _numba
except ImportError:  # pragma: no cover - numba is a declared dependency
    _numba = None

AVAILABLE: bool = _numba is not None
"""Whether numba is importable (the compiled kernels exist)."""
INSTALL_HINT = "install numba (pip install numba, a dependency of this package)"
KERNELS = ("auto", "python", "compiled")
"""Values of the controllers' ``kernel`` option: 'python' = the readable reference path, 'compiled'
= the numba kernels (an error without numba), 'auto' = compiled when numba is installed."""


def njit(fn: Callable | None = None, **options: Any) -> Any:
    """numba's ``njit`` with the project's options: cached on disk, numpy error model, no fastmath.

    ``fastmath`` stays off (no reassociation, no fused multiply-add): the kernels must round
    exactly as the Python reference does. Without numba the function is returned unchanged (it
    is then never called: ``kernel = 'auto'`` resolves to 'python').
    """
    opts = {"cache": True, "error_model": "numpy", "nogil": True, **options}

    def wrap(f: Callable) -> Any:
        return _numba.njit(**opts)(f) if AVAILABLE else f

    return wrap(fn) if fn is not None else wrap


def resolve_kernel(kernel: str, field: str = "kernel") -> str:
    """'python' or 'compiled' for a ``kernel`` option value; a ConfigError naming ``field`` otherwise."""
    if kernel not in KERNELS:
        raise ConfigError(f"{field}: must be one of {', '.join(KERNELS)}, got {kernel!r}")
    if kernel == "auto":
        return "compiled" if AVAILABLE else "python"
    if kernel == "compiled" and not AVAILABLE:
        raise ConfigError(f"{field}: 'compiled' needs numba, which is not installed; {INSTALL_HINT}")
    return kernel


if AVAILABLE and sys.platform.startswith("linux"):
    from numba import types as _types

    _clock_gettime = _types.ExternalFunction("clock_gettime", _types.int32(_types.int32, _types.voidptr))
    _CLOCK_MONOTONIC = 1  # Linux; the clock of time.perf_counter_ns

    @njit
    def now_ns(buf):  # noqa: ANN001, ANN201 - (2,) int64 scratch -> monotonic time [ns]
        """CLOCK_MONOTONIC in nanoseconds, inside a kernel (``buf``: an int64 (2,) scratch array)."""
        _clock_gettime(_CLOCK_MONOTONIC, buf.ctypes)
        return buf[0] * 1_000_000_000 + buf[1]

    TIMED = True
else:

    @njit
    def now_ns(buf):  # noqa: ANN001, ANN201
        """No clock inside kernels on this platform: 0 (phase times are then not split)."""
        return 0

    TIMED = False
"""Whether kernels can time their own phases (Linux: CLOCK_MONOTONIC, the clock of perf_counter)."""


def recorder(cls: type) -> Callable[..., Any]:
    """A fast constructor of the frozen dataclass ``cls`` taking its fields positionally.

    It sets the instance's ``__dict__`` in one go (what the generated ``__init__`` does one
    ``object.__setattr__`` at a time): about 0.3 us instead of 1.3 us for
    :class:`controllers.base.Diagnostics`. For dataclasses without ``__post_init__`` or
    ``__slots__`` (their own constructor is returned otherwise); nothing is validated.
    """
    import dataclasses

    if hasattr(cls, "__post_init__") or "__slots__" in vars(cls):
        return cls
    names = tuple(f.name for f in dataclasses.fields(cls))
    args = ", ".join(f"a{i}" for i in range(len(names)))
    pairs = ", ".join(f"{name!r}: a{i}" for i, name in enumerate(names))
    scope = {"_new": object.__new__, "_set": object.__setattr__, "_cls": cls}
    exec(f"def make({args}):\n    o = _new(_cls)\n    _set(o, '__dict__', {{{pairs}}})\n    return o", scope)  # noqa: S102
    make = scope["make"]
    make.__doc__ = f"A {cls.__name__} from its {len(names)} fields in order ({', '.join(names)})."
    return make


def _purge_stale_cache() -> None:
    """Drop numba's cached kernels when any source of this package changed.

    numba checks only the stamp of the file defining a kernel, not of the kernels it calls from
    other files; a hash of every source here, kept beside the cache, catches those changes.
    """
    import hashlib
    import os
    from pathlib import Path

    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    here = Path(__file__).resolve().parent
    cache = here / "__pycache__"
    digest = hashlib.sha256()
    for src in sorted(here.glob("*.py")):
        digest.update(src.name.encode())
        digest.update(src.read_bytes())
    stamp = cache / "kernels.sha256"
    want = digest.hexdigest()
    try:
        if stamp.read_text() == want:
            return
    except OSError:
        pass
    try:
        cache.mkdir(exist_ok=True)
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
        stamp.write_text(want)
    except OSError:  # a read-only install: numba then caches elsewhere
        pass


if AVAILABLE:
    _purge_stale_cache()


def compiled_model(robot: Any, Tc: float) -> Any:
    """The Euler model (3) of ``robot`` at ``Tc`` on compiled kernels where they exist, else
    ``robot.discrete(Tc)``.

    The EDDM's analytic model gets :class:`models.fast.eddm.CompiledEddmModel` (every method a
    kernel, fused MPC steps) unless its reference methods were replaced at run time
    (:func:`models.eddm.analytic.reference_unmodified`); a Pinocchio serial chain of revolute joints
    gets :class:`models.fast.chain.CompiledChainModel` (compiled ABA and its derivatives); other arms
    keep their own model.
    """
    from models.eddm.analytic import EddmAnalytic, reference_unmodified

    if AVAILABLE and type(robot) is EddmAnalytic and reference_unmodified():
        from models.fast.eddm import CompiledEddmModel

        return CompiledEddmModel(robot, Tc)
    if AVAILABLE and type(robot).__name__ == "PinocchioModel":
        from models.fast.chain import CompiledChainModel, chain_constants

        K = chain_constants(robot)
        if K is not None:
            return CompiledChainModel(robot, Tc, K)
    return robot.discrete(Tc)


_NULL_CLOCK: Any = None
_NULL_CLOCK_ENGINE: Any = None  # the JIT engine owning the clock's machine code: kept alive with it


def null_clock() -> Any:
    """A native ``double clock(void)`` that returns 0 (a ctypes function pointer), made once per
    process, or None without numba (or where LLVM cannot make it).

    :class:`models.plants.MujocoPlant` installs it as MuJoCo's ``mjcb_time``: MuJoCo reads that clock
    twice around each stage of every step for its profiler (``MjData.timer``), and for a two-link
    arm those reads were about 30 % of ``mj_step`` (2.0 us against 1.4 us per step, the same state
    to the last bit). It is one LLVM instruction compiled by llvmlite (numba's code generator),
    about 10 ms, without numba's own start-up (about 0.4 s, which a numba ``cfunc`` would cost
    every process, the reference path's included).
    """
    global _NULL_CLOCK, _NULL_CLOCK_ENGINE
    if _NULL_CLOCK is None and AVAILABLE:
        import ctypes

        try:
            import llvmlite.binding as llvm

            llvm.initialize_native_target()
            llvm.initialize_native_asmprinter()
            module = llvm.parse_assembly("define double @zero_clock() {\n  ret double 0.0\n}\n")
            machine = llvm.Target.from_default_triple().create_target_machine()
            engine = llvm.create_mcjit_compiler(module, machine)
            engine.finalize_object()
            address = engine.get_function_address("zero_clock")
        except Exception:  # pragma: no cover - an LLVM without a JIT for this platform
            return None
        _NULL_CLOCK_ENGINE = engine
        _NULL_CLOCK = ctypes.CFUNCTYPE(ctypes.c_double)(address)
    return _NULL_CLOCK


_WARM: dict[str, float] = {}


def warm_up(modules: tuple[str, ...] = ("eddm", "qp", "mpc", "ctc", "chain")) -> dict[str, float]:
    """Compile (or load from the disk cache) the kernels of ``modules`` (default: all) for the
    project's argument types, each once per process.

    Returns ``{module: seconds}`` of each warmed module's first call in this process (about
    0.1-0.5 s per module from the cache, tens of seconds on a cold cache); a module already warm
    costs nothing. Empty without numba.
    """
    if not AVAILABLE:
        return dict(_WARM)
    import importlib

    for name in modules:
        full = f"models.fast.{name}"
        if full in _WARM:
            continue
        mod = importlib.import_module(full)
        t0 = time.perf_counter()
        mod.warm_up()
        _WARM[full] = time.perf_counter() - t0
    return dict(_WARM)
