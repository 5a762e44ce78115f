"""Worker processes for sweeps and studies, and the one supervisor that starts, watches and replaces them.

Every run of ``bench sweep`` and of the ``pool`` engine of ``bench robust`` executes in a worker
process (also with one job, or one run left): a controller that segfaults, aborts, is killed,
hangs or is stopped costs its own run only. The :class:`Supervisor` holds ``jobs`` workers and
hands each a :class:`Job` at a time; a job yields one output per run. Its contract:

- **Time limits.** Each output of a job has a limit [s] (:func:`default_timeout`: a generous
  bound from the run's :func:`expected_cost`; ``--run-timeout S`` sets one bound for every run).
  The clock of an output runs from the moment the worker is ready and the previous output came,
  stops while the worker compiles or loads numba kernels (the one-time JIT of a fresh checkout is
  not the run's time), and counts only what the supervisor watched (a sweep suspended with
  Ctrl-Z and resumed does not time its runs out). A run over its limit is a ``timeout`` event
  ("timed out after ..."): its worker is killed and a new one takes the next job.
- **Liveness.** Each worker's watchdog thread ticks a shared counter every
  :data:`WATCHDOG_PERIOD`; a busy worker whose counter and CPU time (Linux: ``/proc``) both stand
  still for :data:`LIVENESS_TIMEOUT` (stopped by SIGSTOP, or frozen) is a ``timeout`` event too,
  killed and replaced, without waiting for the run's limit.
- **Deaths.** A worker that dies (OOM kill, segfault, abort, SIGKILL) gives a ``died`` event
  naming the signal or exit code; the caller decides whether to retry (return the job again).
- **Dying with the parent.** Workers exit when the process that started them dies, even by
  SIGKILL: PR_SET_PDEATHSIG on Linux and, everywhere, the watchdog thread's ``os.getppid()`` poll.
- **Signals.** Workers ignore SIGINT (a Ctrl-C to the whole process group does not tear a run in
  a worker; the parent decides) and die of SIGTERM. If :meth:`Supervisor.run` is left by an
  exception (the caller's signal handler raising inside ``armed()``, or a failing event
  handler), every output already sent is still handed to the handler, then the workers are
  killed at once (they hold nothing not already sent) and the exception goes on.
- **Start.** Forked where that is safe (Linux, one thread: :func:`start_method`), inheriting what
  the parent imported and registered; spawned elsewhere, or when the caller asks (the study).
  A forked worker closes its copies of the parent's other descriptors (:data:`PARENT_ONLY_FDS`:
  the folder locks; the other workers' pipes). Workers start with ``MUJOCO_GL=disable`` unless
  the user set it (they never render; MuJoCo's GLFW probe would print on the parent's stderr).
"""

from bench.workers.process import PARENT_ONLY_FDS, die_with_parent, start_method
from bench.workers.supervisor import (
    LIVENESS_TIMEOUT,
    RUN_TIMEOUT_FLOOR,
    RUN_TIMEOUT_PER_UNIT,
    WORKER_START_TIMEOUT,
    Event,
    Handler,
    Job,
    Supervisor,
    check_run_timeout,
    default_timeout,
    expected_cost,
)

__all__ = [
    "LIVENESS_TIMEOUT",
    "PARENT_ONLY_FDS",
    "RUN_TIMEOUT_FLOOR",
    "RUN_TIMEOUT_PER_UNIT",
    "WORKER_START_TIMEOUT",
    "Event",
    "Handler",
    "Job",
    "Supervisor",
    "check_run_timeout",
    "default_timeout",
    "die_with_parent",
    "expected_cost",
    "start_method",
]
