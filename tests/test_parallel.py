"""gcodegen.parallel: chunked work in forked processes behaves like the same work in this process."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcodegen.parallel import imap_chunks, layer_chunks
from holeopt.errors import UserError


def _squares(shared, lo, hi):
    return [shared[i] ** 2 for i in range(lo, hi)], os.getpid()


def _fails_on_second_chunk(shared, lo, hi):
    if lo > 0:
        raise UserError(f"layer {lo}: broken outline")
    return lo


def _dies(shared, lo, hi):
    if lo > 0:
        os._exit(3)  # a worker killed from outside (out-of-memory killer, kill -9)
    return lo


def _nested(shared, lo, hi):
    return [sum(part) for part in imap_chunks(lambda s, a, b: list(range(a, b)), None, [(lo, hi)], 2)]


def test_chunks_cover_every_layer_once_and_depend_only_on_the_count():
    for n in (0, 1, 2, 3, 15, 16, 17, 100, 1001):
        chunks = layer_chunks(n)
        assert [i for lo, hi in chunks for i in range(lo, hi)] == list(range(n))
        assert len(chunks) <= 8 and all(hi - lo >= 2 for lo, hi in chunks[:-1])


def test_results_in_chunk_order_from_other_processes():
    data = list(range(50))
    chunks = layer_chunks(len(data))
    forked = list(imap_chunks(_squares, data, chunks, 2))
    here = list(imap_chunks(_squares, data, chunks, 1))
    assert [values for values, _ in forked] == [values for values, _ in here]
    assert {pid for _, pid in forked} - {os.getpid()}, "no chunk ran in a worker"
    assert {pid for _, pid in here} == {os.getpid()}


def test_an_error_in_a_worker_reaches_the_caller():
    with pytest.raises(UserError, match="layer 2: broken outline"):
        list(imap_chunks(_fails_on_second_chunk, None, [(0, 2), (2, 4), (4, 6)], 2))


def test_a_dead_worker_is_an_error_not_a_hang():
    with pytest.raises(UserError, match="worker process died"):
        list(imap_chunks(_dies, None, [(0, 2), (2, 4), (4, 6)], 2))


def test_nested_use_runs_the_inner_work_in_the_worker():
    assert [r for part in imap_chunks(_nested, None, [(0, 3), (3, 6)], 2) for r in part] == [3, 12]


def test_without_process_pools_the_work_runs_here(monkeypatch):
    import gcodegen.parallel as parallel

    def no_semaphores(*args, **kwargs):
        raise OSError(38, "Function not implemented")  # what sem_open gives without /dev/shm

    monkeypatch.setattr(parallel, "ProcessPoolExecutor", no_semaphores)
    data = list(range(20))
    results = list(imap_chunks(_squares, data, layer_chunks(len(data)), 2))
    assert [v for values, _ in results for v in values] == [i * i for i in data]
    assert {pid for _, pid in results} == {os.getpid()}


_POOLS_FOREVER = r'''
import sys, time
from gcodegen.parallel import imap_chunks
def chunk(shared, lo, hi):
    time.sleep(0.01)
    return lo
try:
    print("ready", flush=True)  # past the imports: a Ctrl-C from now on is the program's to answer
    while True:  # pools start and end all the time: a Ctrl-C lands at every stage of a pool's life
        list(imap_chunks(chunk, None, [(i, i + 1) for i in range(8)], 2))
except KeyboardInterrupt:
    print("interrupted", file=sys.stderr)
    sys.exit(130)
'''


def test_ctrl_c_at_any_moment_of_a_pools_life_is_quiet_and_ends_the_program():
    """A Ctrl-C while workers are forked, working or being killed: the program ends at once with its own
    message, no worker's traceback and no hang (workers forked before they ignore SIGINT; the pool's
    manager thread crashing on cancelled chunks)."""
    delays = random.Random(7)
    for _ in range(12):
        proc = subprocess.Popen([sys.executable, "-c", _POOLS_FOREVER], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, cwd=Path(__file__).resolve().parents[1], start_new_session=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        assert proc.stdout.readline().strip() == "ready"  # not during the interpreter's start (a loaded machine)
        time.sleep(0.05 + 0.4 * delays.random())
        os.killpg(proc.pid, signal.SIGINT)  # a terminal's Ctrl-C: the whole foreground group
        try:
            _, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail("the program hung after Ctrl-C")
        assert (proc.returncode, err.strip().splitlines()) == (130, ["interrupted"])
