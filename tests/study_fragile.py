"""A controller that kills its own worker process, to test that studies survive dead workers (--import).

``fragile-ctc`` is CTC-PID whose tenth step SIGKILLs the process it runs in, as chosen by the
environment: ``STUDY_FRAGILE_MODE=always``, or ``once`` (the first such step of the whole test,
claimed atomically through the file ``STUDY_FRAGILE_MARKER``); anything else never kills.
"""

import os
import signal

from controllers.registry import Entry, entries, entry, register

NAME = "fragile-ctc"


class FragileCtc:
    """CTC-PID that may kill its process at its tenth step."""

    def __init__(self, inner):
        self.inner = inner
        self.horizon = inner.horizon
        self.k = 0

    def reset(self, x0, u_prev=None):
        self.k = 0
        self.inner.reset(x0, u_prev)

    def step(self, x, ref):
        self.k += 1
        if self.k == 10 and _should_die():
            os.kill(os.getpid(), signal.SIGKILL)
        return self.inner.step(x, ref)


def _should_die() -> bool:
    mode = os.environ.get("STUDY_FRAGILE_MODE", "never")
    if mode == "always":
        return True
    if mode != "once":
        return False
    try:
        fd = os.open(os.environ["STUDY_FRAGILE_MARKER"], os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return False
    os.close(fd)
    return True


if NAME not in entries():
    base = entry("ctc-pid")
    register(
        Entry(
            NAME,
            lambda config, Tc, robot: FragileCtc(base.factory(config, Tc, robot)),
            base.config_cls,
            base.defaults,
            frozenset({"ctc"}),
            description="CTC-PID that kills its worker (tests)",
        )
    )
