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

Assumption of the ``"processes"`` mode: a task changes nothing the caller reads afterwards
except through its return value (a child's changes stay in the child). Every task given
here is a pure function of its inputs.
"""

from __future__ import annotations

import os
import pickle
import threading
import traceback
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Literal, TypeVar

__all__ = ["MODES", "Mode", "SideBySideError", "side_by_side", "resolved_mode"]

T = TypeVar("T")
#: How :func:`side_by_side` runs its tasks.
Mode = Literal["processes", "threads"]
MODES: tuple[str, ...] = ("processes", "threads")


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


def side_by_side(tasks: Sequence[Callable[[], T]], mode: str = "threads",
                 threads: bool = True) -> list[T]:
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
    """
    forked = resolved_mode(mode) == "processes"
    if len(tasks) <= 1 or not (forked or threads):
        return [t() for t in tasks]
    if not forked:
        with ThreadPoolExecutor(max_workers=len(tasks) - 1,
                                thread_name_prefix="rcrid-side-by-side") as pool:
            futures = [pool.submit(_outcome, t) for t in tasks[1:]]
            outcomes = [_outcome(tasks[0])] + [f.result() for f in futures]
        return _unpack(outcomes)
    children: list[tuple[int, int]] = []
    try:
        for t in tasks[1:]:
            children.append(_fork(t))
        outcomes = [_outcome(tasks[0])]
        if outcomes[0][0] == "raised":  # the first task's exception wins: stop the others
            raise outcomes[0][1]
        while children:
            pid, fd = children.pop(0)
            outcomes.append(_collect(pid, fd, len(outcomes)))
    except BaseException:  # interrupted here (Ctrl-C, a worker's death): no worker outlives it
        for pid, fd in children:
            _kill(pid, fd)
        raise
    return _unpack(outcomes)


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


def _collect(pid: int, fd: int, k: int) -> tuple:
    """Read the result of the child ``pid`` and reap it (killed if this is interrupted)."""
    chunks = []
    try:
        while chunk := os.read(fd, 1 << 20):
            chunks.append(chunk)
    except BaseException:
        _kill(pid, fd)
        raise
    os.close(fd)
    _, status = os.waitpid(pid, 0)
    data = b"".join(chunks)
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
