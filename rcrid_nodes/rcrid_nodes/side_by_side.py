"""Independent pipeline stages side by side: in forked worker processes or in threads.

The stages that do not depend on each other (the gamma bound of each validation condition,
the worst-case performance beside the gain bounds, the two halves of the gain-bound
frequency axis, the Lawson sequences of the fit's starts) are run together by
:func:`side_by_side`. Two ways, the same numbers (each task is the same code on the same
data; results come back in task order):

- ``"processes"``: the first task runs in this process, every other one in a child made by
  ``fork`` (it inherits the data, nothing is sent to it); its result comes back pickled
  through a pipe, an exception it raises is raised here, and warnings it issues are issued
  here again. Two cores give two times the speed of one, where threads give almost nothing:
  the stages are many small numpy operations, mostly holding the GIL (issue 12, item 6:
  the performance and the gain bounds took 2.1 s side by side in threads, 2.3 s one after
  the other). ``fork`` is only safe in a process with no other thread (a child gets a copy
  of every lock, held or not): with another Python thread running, or without ``os.fork``,
  the tasks run in threads instead. A process with threads that Python does not see (ROS 2
  middleware: the identification node) must ask for ``"threads"``; the command line
  (``rcrid analyze``) asks for ``"processes"``.
- ``"threads"``: a thread per task (numpy releases the GIL in its loops).

At most :func:`default_at_once` tasks of one call run at once (the first one in this
process included): a plan with many validation conditions does not fork a child per
condition on a small machine. The next task starts when a worker has delivered its
result; which worker runs a task never changes its result.

Assumption of the ``"processes"`` mode: a task changes nothing the caller reads afterwards
except through its return value (a child's changes stay in the child). Every task given
here is a pure function of its inputs.
"""

from __future__ import annotations

import os
import pickle
import selectors
import threading
import traceback
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Literal, TypeVar

__all__ = ["MIN_AT_ONCE", "MODES", "Mode", "SideBySideError", "default_at_once", "resolved_mode",
           "side_by_side"]

T = TypeVar("T")
#: How :func:`side_by_side` runs its tasks.
Mode = Literal["processes", "threads"]
MODES: tuple[str, ...] = ("processes", "threads")
#: Tasks of one call that may run at once on any machine: every call of the default plan
#: has at most 3 (fit starts, validation conditions, the performance beside the two halves
#: of the gain bounds), so the cap changes nothing there; the former thread pool of the
#: gamma stage had 4.
MIN_AT_ONCE = 4


class SideBySideError(RuntimeError):
    """A worker process died or sent a result that cannot be read (message says which)."""


def resolved_mode(mode: str) -> str:
    """The mode :func:`side_by_side` will use for ``mode`` in this process now.

    ``"processes"`` becomes ``"threads"`` where ``fork`` is not available or another Python
    thread is running (module docstring).

    Raises
    ------
    ValueError
        ``mode`` is not one of :data:`MODES`.
    """
    if mode not in MODES:
        raise ValueError(f"side_by_side: mode must be one of {', '.join(MODES)}, got {mode!r}")
    if mode == "processes" and (not hasattr(os, "fork") or threading.active_count() > 1):
        return "threads"
    return mode


def default_at_once() -> int:
    """Tasks of one :func:`side_by_side` call run at once by default.

    The cores this process may use, at least :data:`MIN_AT_ONCE`.
    """
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(MIN_AT_ONCE, cores)


def side_by_side(tasks: Sequence[Callable[[], T]], mode: str = "threads",
                 threads: bool = True, at_once: int | None = None) -> list[T]:
    """Run ``tasks`` (functions without arguments) together; their results in task order.

    Parameters
    ----------
    tasks : sequence of callable
        Independent pure computations.
    mode : {"processes", "threads"}
        Forked workers or threads (module docstring); the same results either way.
    threads : bool
        Where the tasks do not run in forked workers (``mode="threads"``, or the fallback):
        in threads (default), or one after the other (``False``: for tasks that would only
        contend for the GIL).
    at_once : int, optional
        Most tasks running at the same time, the first one (in this process) included;
        default :func:`default_at_once`. The others wait for a free worker.

    Returns
    -------
    list
        ``[task() for task in tasks]``.

    Raises
    ------
    Exception
        The exception of the first task (in task order) that raised one.
    SideBySideError
        A worker process died without a result (killed, out of memory).
    ValueError
        ``at_once`` is below 1, or ``mode`` is not one of :data:`MODES`.
    """
    limit = default_at_once() if at_once is None else int(at_once)
    if limit < 1:
        raise ValueError(f"side_by_side: at_once must be at least 1, got {at_once!r}")
    forked = resolved_mode(mode) == "processes"
    if len(tasks) <= 1 or limit == 1 or not (forked or threads):
        return [t() for t in tasks]
    if not forked:
        with ThreadPoolExecutor(max_workers=min(limit - 1, len(tasks) - 1),
                                thread_name_prefix="rcrid-side-by-side") as pool:
            futures = [pool.submit(_outcome, t) for t in tasks[1:]]
            outcomes = [_outcome(tasks[0])] + [f.result() for f in futures]
        return _unpack(outcomes)
    return _unpack(_forked(tasks, limit))


def _forked(tasks: Sequence[Callable[[], Any]], limit: int) -> list[tuple]:
    """Outcomes of ``tasks``: the first here, the others in forked children.

    At most ``limit - 1`` children run beside the first task, ``limit`` after it; each is
    read as it delivers and its place given to the next task.
    """
    outcomes: list[tuple | None] = [None] * len(tasks)
    pending = list(range(1, len(tasks)))
    running: dict[int, tuple[int, int, list[bytes]]] = {}  # fd -> (task, pid, chunks)
    sel = selectors.DefaultSelector()

    def start(slots: int) -> None:
        while pending and len(running) < slots:
            k = pending.pop(0)
            pid, fd = _fork(tasks[k])
            running[fd] = (k, pid, [])
            sel.register(fd, selectors.EVENT_READ)

    try:
        start(limit - 1)
        outcomes[0] = _outcome(tasks[0])
        if outcomes[0][0] == "raised":  # the first task's exception wins: stop the others
            raise outcomes[0][1]
        start(limit)
        while running:
            for key, _ in sel.select():
                fd = key.fd
                k, pid, chunks = running[fd]
                chunk = os.read(fd, 1 << 20)
                if chunk:
                    chunks.append(chunk)
                    continue
                sel.unregister(fd)
                del running[fd]
                os.close(fd)
                _, status = os.waitpid(pid, 0)
                outcomes[k] = _delivered(b"".join(chunks), pid, status, k)
                start(limit)
    except BaseException:  # interrupted here (Ctrl-C, a worker's death): no worker outlives it
        for fd, (_, pid, _) in running.items():
            _kill(pid, fd)
        raise
    finally:
        sel.close()
    return outcomes  # type: ignore[return-value]


def _outcome(task: Callable[[], Any]) -> tuple:
    try:
        return ("ok", task(), [])
    except BaseException as exc:  # re-raised in task order by _unpack
        return ("raised", exc)


def _unpack(outcomes: list[tuple]) -> list[Any]:
    for o in outcomes:
        if o[0] == "raised":
            raise o[1]
    out = []
    for o in outcomes:
        for w in o[2]:  # warnings of a child, issued again here
            warnings.warn_explicit(w["message"], w["category"], w["filename"], w["lineno"])
        out.append(o[1])
    return out


def _fork(task: Callable[[], Any]) -> tuple[int, int]:
    """Start ``task`` in a forked child; ``(pid, read end of its result pipe)``."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: run, send, leave without running the parent's exit handlers
        code = 0
        try:
            os.close(r)
            _die_with_parent()
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                try:
                    payload: tuple = ("ok", task())
                except BaseException as exc:
                    payload = ("raised", exc, traceback.format_exc())
            ws = [{"message": str(c.message), "category": c.category, "filename": c.filename,
                   "lineno": c.lineno} for c in caught]
            try:
                data = pickle.dumps(payload + (ws,), protocol=pickle.HIGHEST_PROTOCOL)
            except Exception as exc:  # cannot be pickled: say what
                what = "exception" if payload[0] == "raised" else "result"
                text = payload[2] if payload[0] == "raised" else ""
                data = pickle.dumps(("raised", SideBySideError(
                    f"side_by_side: a worker's {what} cannot be sent back ({exc})\n{text}"),
                    "", ws))
            with os.fdopen(w, "wb") as out:
                out.write(data)
        except BaseException:
            code = 1
        finally:
            os._exit(code)
    os.close(w)
    return pid, r


def _die_with_parent() -> None:
    """Linux: the kernel kills this child if the parent dies (best effort, else nothing)."""
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _kill(pid: int, fd: int) -> None:
    """Stop a worker whose result is no longer wanted, and reap it."""
    import signal

    for action in (lambda: os.kill(pid, signal.SIGKILL), lambda: os.waitpid(pid, 0),
                   lambda: os.close(fd)):
        try:
            action()
        except OSError:
            pass


def _delivered(data: bytes, pid: int, status: int, k: int) -> tuple:
    """The outcome of worker ``k`` (pid ``pid``, wait status ``status``) from its bytes."""
    if not data:
        raise SideBySideError(f"side_by_side: worker {k} (pid {pid}) ended without a result "
                              f"(wait status {status}: killed or out of memory)")
    try:
        payload = pickle.loads(data)
    except Exception as exc:
        raise SideBySideError(f"side_by_side: the result of worker {k} cannot be read: "
                              f"{exc}") from exc
    if payload[0] == "raised":
        exc = payload[1]
        if payload[2]:
            exc.add_note(f"(raised in side_by_side worker {k}, pid {pid}:\n{payload[2]})")
        return ("raised", exc)
    return ("ok", payload[1], payload[2])
