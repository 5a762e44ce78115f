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

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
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


KERNEL_SOURCES = ("models/fast", "controllers/mpc", "controllers/qp", "controllers/ctc")
"""Folders (from the project's root) whose modules define numba kernels; their sources are hashed together."""


def _purge_stale_cache() -> None:
    """Drop numba's cached kernels when any kernel source of the project changed.

    numba checks only the stamp of the file defining a kernel, not of the kernels it calls from
    other files (the MPC's kernels call the models' and the QP's); a hash of every kernel source,
    kept beside this package's cache, catches those changes.
    """
    import hashlib
    import os
    from pathlib import Path

    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    root = Path(__file__).resolve().parents[2]
    folders = [root / f for f in KERNEL_SOURCES if (root / f).is_dir()]
    digest = hashlib.sha256()
    for folder in folders:
        for src in sorted(folder.glob("*.py")):
            digest.update(f"{folder.name}/{src.name}".encode())
            digest.update(src.read_bytes())
    stamp = Path(__file__).resolve().parent / "__pycache__" / "kernels.sha256"
    want = digest.hexdigest()
    try:
        if stamp.read_text() == want:
            return
    except OSError:
        pass
    try:
        for folder in folders:
            cache = folder / "__pycache__"
            for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
                f.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        stamp.write_text(want)
    except OSError:  # a read-only install: numba then caches elsewhere
        pass


if AVAILABLE:
    _purge_stale_cache()


@dataclass(frozen=True)
class KernelModel:
    """A robot model as the MPC kernels take it (:mod:`models.fast.model`)."""

    P: Any
    """The constants: the EDDM's parameter vector (1-D) or a serial chain's constants (2-D)."""
    kernel_modules: tuple[str, ...]
    """The kernel modules it runs (for :func:`warm_up`)."""


def kernel_model(robot: Any, Tc: float, who: str = "the MPC") -> KernelModel:
    """``robot``'s prediction model (3) at ``Tc`` for the kernels, from its
    :meth:`models.robot.RobotModel.kernel_constants`; a ConfigError naming ``who`` when the kernels
    do not cover the arm (they model the EDDM and serial chains of hinge joints)."""
    P = robot.kernel_constants()
    if P is None:
        raise ConfigError(
            f"robot: {who} models serial chains of hinge joints (and the EDDM); {robot.name} is not one "
            "(a slide joint, or a joint whose parent is not the previous one): use ctc-pid or ctc-pid2dof"
        )
    if not (math.isfinite(Tc) and Tc > 0.0):
        raise ConfigError(f"Tc: must be a finite number > 0 [s], got {Tc!r}")
    return KernelModel(P, ("eddm",) if P.ndim == 1 else ("chain", "chain_derivatives"))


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


def warm(name: str, fn: Callable[[], Any]) -> None:
    """Run ``fn`` (a kernel module's warm-up: compile, or load from the disk cache) once per process under
    the key ``name``, and keep its time (:func:`warm_up` returns them)."""
    if not AVAILABLE or name in _WARM:
        return
    t0 = time.perf_counter()
    fn()
    _WARM[name] = time.perf_counter() - t0


def warm_up(modules: tuple[str, ...] = ("eddm", "chain")) -> dict[str, float]:
    """Compile (or load from the disk cache) the kernels of ``modules`` (names in this package, or dotted
    module paths, each with a ``warm_up()``) for the project's argument types, each once per process.

    Returns ``{module: seconds}`` of every warm-up done in this process so far (about 0.1-0.5 s per
    module from the cache, tens of seconds on a cold cache); a module already warm costs nothing. Empty
    without numba.
    """
    import importlib

    for name in modules:
        full = name if "." in name else f"models.fast.{name}"
        warm(full, lambda full=full: importlib.import_module(full).warm_up())
    return dict(_WARM)
