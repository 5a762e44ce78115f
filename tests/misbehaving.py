"""Controllers that misbehave in their worker process, to test the supervisor (import it, or --import it).

Each is CTC-PID until its fifth step, then:

- ``hang-ctc``: ``step`` never returns (it sleeps);
- ``stop-ctc``: stops its own process (SIGSTOP), after writing its pid to ``$MISBEHAVING_DIR/stopped``;
- ``abort-ctc``: calls ``os.abort()`` (SIGABRT; no core file is written);
- ``kill-ctc``: SIGKILLs its own process;
- ``counted-ctc``: counts the runs started in ``$MISBEHAVING_DIR`` (files ``started-N``, claimed
  atomically) and, in run number ``$MISBEHAVING_HANG_AT`` (if set), writes its pid to
  ``$MISBEHAVING_DIR/hanging`` and never returns; every other run is plain CTC-PID.
"""

import faulthandler
import os
import resource
import signal
import time
from pathlib import Path

from controllers.registry import Entry, entries, entry, register

MISBEHAVE_STEP = 5


def _hang() -> None:
    while True:
        time.sleep(3600)


def _stop() -> None:
    (Path(os.environ["MISBEHAVING_DIR"]) / "stopped").write_text(str(os.getpid()))
    os.kill(os.getpid(), signal.SIGSTOP)


def _abort() -> None:
    faulthandler.disable()  # pytest's dump of the worker's stack would only clutter the test output
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    os.abort()


def _kill() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def _run_number() -> int:
    """The number of this run among those started in $MISBEHAVING_DIR (1, 2, ...)."""
    d = Path(os.environ["MISBEHAVING_DIR"])
    n = 1
    while True:
        try:
            os.close(os.open(d / f"started-{n}", os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            return n
        except FileExistsError:
            n += 1


class Misbehaving:
    """CTC-PID that acts ``act()`` (if given) at its fifth step."""

    def __init__(self, inner, act):
        self.inner = inner
        self.horizon = inner.horizon
        self.act = act
        self.k = 0

    def reset(self, x0, u_prev=None):
        self.k = 0
        self.inner.reset(x0, u_prev)

    def step(self, x, ref):
        self.k += 1
        if self.k == MISBEHAVE_STEP and self.act is not None:
            self.act()
        return self.inner.step(x, ref)


def _counted_act():
    n = _run_number()
    if str(n) != os.environ.get("MISBEHAVING_HANG_AT"):
        return None

    def hang() -> None:
        (Path(os.environ["MISBEHAVING_DIR"]) / "hanging").write_text(str(os.getpid()))
        _hang()

    return hang


ACTS = {
    "hang-ctc": lambda: _hang,
    "stop-ctc": lambda: _stop,
    "abort-ctc": lambda: _abort,
    "kill-ctc": lambda: _kill,
}
ACTS["counted-ctc"] = _counted_act

base = entry("ctc-pid")
for name, make_act in ACTS.items():
    if name not in entries():
        register(
            Entry(
                name,
                lambda config, Tc, robot, make_act=make_act: Misbehaving(
                    base.factory(config, Tc, robot), make_act()
                ),
                base.config_cls,
                base.defaults,
                frozenset({"ctc"}),
                description=f"CTC-PID that misbehaves at its step {MISBEHAVE_STEP} (tests)",
            )
        )
