"""rcrid_nodes.side_by_side: forked workers and threads give the tasks' results, in order.

Each property is checked against what the tasks themselves report (their process ids, a
child killed by a signal) and against running them one after the other.
"""

from __future__ import annotations

import os
import signal
import threading
import time
import warnings

import numpy as np
import pytest

from rcrid_nodes.side_by_side import SideBySideError, resolved_mode, side_by_side


def _no_children_left() -> bool:
    try:
        os.waitpid(-1, os.WNOHANG)
    except ChildProcessError:
        return True
    return False


def _work(seed: int):
    def task():
        rng = np.random.default_rng(seed)
        a = rng.standard_normal((200, 4, 4))
        return os.getpid(), np.linalg.eigvalsh(a @ a.transpose(0, 2, 1))
    return task


@pytest.mark.parametrize("mode", ["processes", "threads"])
def test_results_in_task_order_equal_one_after_the_other(mode):
    tasks = [_work(s) for s in (3, 5, 7)]
    got = side_by_side(tasks, mode)
    want = [t() for t in tasks]
    for (_pid, values), (_, ref) in zip(got, want, strict=True):
        np.testing.assert_array_equal(values, ref)
    pids = [pid for pid, _ in got]
    assert pids[0] == os.getpid()  # the first task runs here
    if mode == "processes":  # the others in children of their own
        assert len(set(pids)) == 3
    else:
        assert set(pids) == {os.getpid()}
    assert _no_children_left()


def test_one_after_the_other_where_not_forked():
    """``threads=False``: without forked workers the tasks run in this thread, in order."""
    order = []

    def task(i):
        def run():
            order.append(i)
            return threading.get_ident()
        return run

    assert side_by_side([task(0), task(1), task(2)], "threads", threads=False) == [
        threading.get_ident()] * 3
    assert order == [0, 1, 2]
    pids = side_by_side([os.getpid, os.getpid], "processes", threads=False)
    assert pids[0] == os.getpid() != pids[1]  # forked workers are still used


def test_workers_run_at_the_same_time():
    """Two tasks that each wait for the other's file can only finish side by side."""
    def meet(mine: str, other: str):
        def task():
            open(mine, "w").close()
            t0 = time.monotonic()
            while not os.path.exists(other):
                if time.monotonic() - t0 > 20:
                    return False
                time.sleep(0.01)
            return True
        return task

    base = f"/tmp/rcrid-sbs-{os.getpid()}"
    try:
        assert side_by_side([meet(base + "a", base + "b"), meet(base + "b", base + "a")],
                            "processes") == [True, True]
    finally:
        for x in "ab":
            if os.path.exists(base + x):
                os.remove(base + x)


def _most_at_once(spans: list[tuple[float, float]]) -> int:
    """Largest number of ``(start, end)`` spans that overlap."""
    events = sorted([(t0, 1) for t0, _ in spans] + [(t1, -1) for _, t1 in spans],
                    key=lambda e: (e[0], e[1]))
    most = now = 0
    for _, step in events:
        now += step
        most = max(most, now)
    return most


@pytest.mark.parametrize("mode", ["processes", "threads"])
def test_at_most_at_once_tasks_run_together(mode):
    """Seven tasks with ``at_once=3``: never more than three at a time, yet side by side.

    Each task reports when it ran (the monotonic clock is the same in every process): a
    worker's place goes to the next task only after it delivered, so the spans prove it.
    """
    def task(i):
        def run():
            t0 = time.monotonic()
            time.sleep(0.15)
            return i, os.getpid(), t0, time.monotonic()
        return run

    got = side_by_side([task(i) for i in range(7)], mode, at_once=3)
    assert [g[0] for g in got] == list(range(7))  # results in task order
    spans = [(g[2], g[3]) for g in got]
    assert 2 <= _most_at_once(spans) <= 3
    if mode == "processes":
        assert got[0][1] == os.getpid() and len({g[1] for g in got[1:]}) == 6
    assert _no_children_left()


def test_at_once_one_runs_here_one_after_the_other():
    assert side_by_side([os.getpid, os.getpid], "processes", at_once=1) == [os.getpid()] * 2
    with pytest.raises(ValueError, match="at_once must be at least 1, got 0"):
        side_by_side([os.getpid, os.getpid], "processes", at_once=0)


def test_large_results_of_workers_at_once():
    """Results far beyond a pipe's buffer from several children delivering together."""
    def big(seed):
        return lambda: np.random.default_rng(seed).standard_normal(300_000)  # 2.4 MB

    tasks = [big(s) for s in range(5)]
    for got, want in zip(side_by_side(tasks, "processes", at_once=3), [t() for t in tasks],
                         strict=True):
        np.testing.assert_array_equal(got, want)
    assert _no_children_left()


class _NamedError(ValueError):
    pass


@pytest.mark.parametrize("mode", ["processes", "threads"])
def test_a_workers_exception_is_raised_here(mode):
    def bad():
        raise _NamedError("line 7 of the data")

    with pytest.raises(_NamedError, match="line 7 of the data") as info:
        side_by_side([lambda: 1, bad, lambda: 3], mode)
    if mode == "processes":  # the worker's traceback comes along
        assert any("bad" in n and "worker 1" in n for n in getattr(info.value, "__notes__", []))
    assert _no_children_left()


def test_the_first_tasks_exception_stops_the_workers():
    t0 = time.monotonic()
    with pytest.raises(_NamedError):
        side_by_side([lambda: (_ for _ in ()).throw(_NamedError("here")),
                      lambda: time.sleep(30)], "processes")
    assert time.monotonic() - t0 < 10  # the sleeping worker was killed, not waited for
    assert _no_children_left()


def test_warnings_of_a_worker_are_issued_here():
    def warns():
        warnings.warn("bound not attained at line 3", RuntimeWarning, stacklevel=1)
        return 2

    with pytest.warns(RuntimeWarning, match="bound not attained at line 3"):
        assert side_by_side([lambda: 1, warns], "processes") == [1, 2]


def test_a_killed_worker_is_a_named_error():
    with pytest.raises(SideBySideError, match="worker 1 .* ended without a result"):
        side_by_side([lambda: 1, lambda: os.kill(os.getpid(), signal.SIGKILL)], "processes")
    assert _no_children_left()


def test_an_unpicklable_result_is_a_named_error():
    with pytest.raises(SideBySideError, match="result cannot be sent back"):
        side_by_side([lambda: 1, lambda: threading.Lock()], "processes")


def test_no_fork_beside_another_thread():
    """With another Python thread running, "processes" falls back to threads (same pid)."""
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, daemon=True)
    t.start()
    try:
        assert resolved_mode("processes") == "threads"
        pids = side_by_side([os.getpid, os.getpid], "processes")
        assert pids == [os.getpid()] * 2
    finally:
        stop.set()
        t.join()
    assert resolved_mode("processes") == "processes"


def test_bad_mode():
    with pytest.raises(ValueError, match="mode must be one of processes, threads"):
        side_by_side([lambda: 1, lambda: 2], "greenlets")
