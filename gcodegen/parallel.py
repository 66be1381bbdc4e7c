"""Per-layer work in chunks of layers, in forked worker processes.

The chunk boundaries depend only on the layer count (`layer_chunks`), never on the number of
workers, and every chunk is computed by the same function whether in a worker or in this process,
so the output is byte-identical for any number of jobs. Workers are forked, so they inherit the
(large, read-only) input instead of receiving it pickled; only each chunk's result is pickled back.

Workers never outlive the command: on Linux each asks the kernel for SIGKILL when its parent dies
(prctl PR_SET_PDEATHSIG, so a SIGKILL or SIGTERM of the parent takes them along), and exits at once if
the parent is already gone (the race between fork and prctl). They ignore SIGINT: Ctrl-C reaches the
whole foreground process group, and only the parent should answer it (one line, no tracebacks from
every worker); the parent then kills them. SIGINT is blocked while the workers are forked, so a Ctrl-C
that lands between a worker's fork and its initializer waits, and the worker discards it. While a pool
lives, a Ctrl-C is also remembered and raised again at the next chunk (`_ctrl_c_remembered`): Python
swallows one that lands in a weakref callback.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from holeopt.errors import UserError

#: layers go in PLAN_CHUNKS chunks of at least this many layers (few heavy layers still spread over the
#: workers; each chunk restarts the skin windows, a few intersections)
MIN_CHUNK_LAYERS = 2
PLAN_CHUNKS = 8

_SHARED: tuple[Callable, Any] | None = None  # (function, input) of the running imap_chunks, for forked workers


def default_jobs() -> int:
    """Worker processes: $STL2GCODE_JOBS, else the CPUs this process may use."""
    env = os.environ.get("STL2GCODE_JOBS", "").strip()
    if env:
        try:
            jobs = int(env)
        except ValueError:
            raise UserError(f"STL2GCODE_JOBS={env!r}: give a whole number of worker processes (1 = no workers)") from None
        if jobs < 1:
            raise UserError(f"STL2GCODE_JOBS={env}: give at least 1")
        return jobs
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def resolve_jobs(jobs: int | None) -> int:
    """`jobs` as a worker count: `default_jobs()` when None, at least 1."""
    return default_jobs() if jobs is None else max(1, int(jobs))


def layer_chunks(n: int) -> list[tuple[int, int]]:
    """[lo, hi) ranges of n layers: PLAN_CHUNKS of them, each at least MIN_CHUNK_LAYERS long."""
    size = max(MIN_CHUNK_LAYERS, -(-n // PLAN_CHUNKS))
    return [(lo, min(lo + size, n)) for lo in range(0, n, size)]


def imap_chunks(func: Callable[[Any, int, int], Any], shared: Any, chunks: Sequence[tuple[int, int]],
                jobs: int) -> Iterator[Any]:
    """func(shared, lo, hi) for each chunk, yielded in chunk order as soon as each is done.

    With jobs > 1 (and fork and process pools available) the chunks run in min(jobs, len(chunks))
    forked processes while the caller consumes the results; otherwise one after the other in this
    process, with the same results.
    """
    global _SHARED
    pool = _fork_pool(min(int(jobs), len(chunks)))
    if pool is None:
        for lo, hi in chunks:
            yield func(shared, lo, hi)
        return
    _SHARED = (func, shared)
    finished = False
    with _ctrl_c_remembered() as interrupted:
        try:
            with _sigint_blocked():  # the pool forks its workers on the first submit
                futures = [pool.submit(_run_chunk, chunk) for chunk in chunks]
            for future in futures:  # not pool.map: on an early exit it cancels the chunks (see below)
                result = future.result()
                if interrupted():
                    raise KeyboardInterrupt
                yield result
            finished = True
        except BrokenProcessPool:
            raise UserError("a worker process died (out of memory?); try STL2GCODE_JOBS=1") from None
        finally:
            if not finished:  # an error, Ctrl-C or a consumer that stopped early: running chunks are not waited for
                _kill_workers(pool)  # the pool sees it broken and fails the chunks not done; none start again
            # nothing cancelled: a cancelled chunk that the broken pool then fails, or that a worker finished
            # before the kill, crashes the pool's manager thread (InvalidStateError), which can hang the exit
            pool.shutdown(wait=True)
            _SHARED = None


@contextmanager
def _ctrl_c_remembered() -> Iterator[Callable[[], bool]]:
    """Inside the block (in the main thread) a Ctrl-C raises KeyboardInterrupt as always and is also
    remembered; the block gets a function saying whether one came, and one that came is raised again
    when the block ends without an exception. Python swallows an exception raised while it runs a
    weakref callback or a __del__ ("Exception ignored in"), and the pools' objects have both: without
    this, such a Ctrl-C was lost and the command ran on."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    came = []

    def on_sigint(signum, frame):
        came.append(signum)
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield lambda: bool(came)
    finally:
        signal.signal(signal.SIGINT, previous)
    if came:
        raise KeyboardInterrupt


def _fork_pool(jobs: int) -> ProcessPoolExecutor | None:
    """A pool of `jobs` forked workers, or None where the work should run in this process: one job,
    no fork, inside a worker already (nested use), or no semaphores (e.g. a container without /dev/shm)."""
    if jobs <= 1 or "fork" not in multiprocessing.get_all_start_methods() or _SHARED is not None:
        return None
    try:
        return ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("fork"),
                                   initializer=_worker_init, initargs=(os.getpid(),))
    except (OSError, NotImplementedError, ImportError):
        return None


#: prctl option: the signal the kernel sends this process when its parent dies (linux/prctl.h)
PR_SET_PDEATHSIG = 1


@contextmanager
def _sigint_blocked() -> Iterator[None]:
    """SIGINT held back from this thread (and from processes forked meanwhile) inside the block; a
    Ctrl-C that arrives meanwhile is delivered when it ends."""
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _worker_init(parent_pid: int) -> None:
    """In each forked worker: die with the parent, leave Ctrl-C to the parent (a Ctrl-C held back
    since the fork is discarded once SIGINT is ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # no libc prctl: the parent still kills its workers on errors
            pass
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


def _kill_workers(pool: ProcessPoolExecutor) -> None:
    """SIGKILL the pool's workers (they hold no state worth saving; the results are discarded)."""
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        try:
            process.kill()
        except (OSError, ValueError, AttributeError):
            pass


def _run_chunk(chunk: tuple[int, int]) -> Any:
    func, shared = _SHARED
    return func(shared, *chunk)
