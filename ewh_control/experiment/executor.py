"""Where a study's independent jobs run: a local process pool or Ray tasks, behind one interface.

    with make_executor("ray", workers=2) as pool:   # or "local"; address="HOST:PORT" joins a cluster
        for x in xs:
            pool.submit(job, x)                     # job: a module-level function, x picklable
        for result in pool.as_completed():          # each job's return value, as jobs finish
            ...

A job is a module-level Python function (Ray takes no builtin) and picklable arguments. Both
executors call the same function with the same arguments in a worker process, so a job gives the
same result on either; a job's exception is raised by as_completed(). Leaving the
block on an exception (Ctrl-C's KeyboardInterrupt too) stops every job still running or queued
and, for Ray, shuts the local instance down; a job must therefore write its outputs atomically
(ewh_control.atomic) so that a rerun resumes from what finished.

Ray (`--executor ray`) retries a task whose worker process died (killed, out of memory) up to
MAX_RETRIES times; an exception the job raises is not retried. Without an address (or
RAY_ADDRESS) a private local instance is started, sized to `workers` CPUs, bound to 127.0.0.1
only, without its dashboard, its session files in a temporary folder removed at the end. With an
address the driver joins that cluster; every node must then have this checkout at the same path
(its workers import the code from it) and see the jobs' work folder at the same path (a shared
file system), as docs/scale.md says.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import socket
import tempfile
import threading
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Iterator

EXECUTORS = ("local", "ray")
MAX_RETRIES = 3  # Ray's retries of a task whose worker process died
POLL_S = 0.2  # wall seconds between the driver's looks at a Ctrl-C while it waits on its jobs
ROOT = Path(__file__).resolve().parents[2]  # the checkout Ray's workers import the code from


def _ignore_sigint() -> None:
    """Pool workers leave Ctrl-C to the driver, which stops them (no traceback per worker)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


class _CtrlC:
    """Inside an executor's block a Ctrl-C only sets a flag, which submit() and as_completed()
    turn into KeyboardInterrupt between their calls into the pool or Ray. Raised by the signal
    handler itself it would land anywhere in their code: in concurrent.futures' wait() between
    taking and releasing the futures' locks it leaves one held, and the pool's manager thread,
    and with it the interpreter's exit, waits for it forever; Ray's code at times swallowed it."""

    _interrupted: threading.Event  # set by the executor's __init__
    _previous_handler = None

    def _watch_ctrl_c(self) -> None:
        self._previous_handler = (signal.signal(signal.SIGINT, lambda signum, frame: self._interrupted.set())
                                  if _main_thread() else None)

    def _check_interrupt(self) -> None:
        if self._interrupted.is_set():
            raise KeyboardInterrupt

    def _unwatch_ctrl_c(self) -> None:
        if self._previous_handler is not None:
            signal.signal(signal.SIGINT, self._previous_handler)
            self._previous_handler = None


class LocalExecutor(_CtrlC):
    """`workers` spawned processes of this machine (concurrent.futures.ProcessPoolExecutor)."""

    def __init__(self, workers: int) -> None:
        self._pool = ProcessPoolExecutor(max_workers=max(1, workers), mp_context=get_context("spawn"),
                                         initializer=_ignore_sigint)
        self._pending: set = set()
        self._interrupted = threading.Event()

    def submit(self, fn: Callable, *args: Any) -> None:
        self._check_interrupt()
        # The pool spawns its workers here: one started while SIGINT is blocked inherits the
        # mask, so a Ctrl-C never reaches it before its initializer ignores it; one that comes
        # meanwhile waits and then sets the flag.
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            self._pending.add(self._pool.submit(fn, *args))
        finally:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})

    def as_completed(self) -> Iterator[Any]:
        while self._pending:
            self._check_interrupt()
            done, self._pending = wait(self._pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
            for future in done:
                yield future.result()

    def __enter__(self) -> LocalExecutor:
        self._watch_ctrl_c()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self._stop(exc_type is None)
        finally:
            self._unwatch_ctrl_c()
        if exc_type is None:
            self._check_interrupt()  # a Ctrl-C after the last job still stops what follows

    def _stop(self, finished: bool) -> None:
        if finished:
            self._pool.shutdown(wait=True)
            return
        # Stop the running jobs too: shutdown() alone would wait for them. Python 3.14 has
        # terminate_workers(); before it, the pool's own table of its processes.
        processes = list(getattr(self._pool, "_processes", None) or {})
        manager = getattr(self._pool, "_executor_manager_thread", None)
        self._pool.shutdown(wait=False, cancel_futures=True)
        for pid in processes:
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        self._pool.shutdown(wait=True)  # the pool, broken now, cleans up what they held
        # shutdown(wait=False) forgot the pool's manager thread; it must end before the
        # interpreter's exit hook wakes it, or that hook may write to the pipe it is closing
        # (Python 3.11: "Exception ignored ... send_bytes" on a loaded machine).
        if manager is not None:
            manager.join(timeout=30)


class ExecutorError(Exception):
    """An executor that cannot start (one line for the user: what is wrong with which option)."""


def _check_reachable(address: str, timeout_s: float = 10.0) -> None:
    """Fail at once on a HOST:PORT nobody listens on: Ray itself would retry it for minutes."""
    host, _, port = address.rpartition(":")
    if "://" in address or address == "auto" or not port.isdigit():
        return  # Ray's own forms (ray://, auto): let it resolve them
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as err:
        raise ExecutorError(f"--address {address}: no Ray cluster answers there ({err.strerror or err})") from None


class RayExecutor(_CtrlC):
    """Ray tasks, one CPU each, on a local instance of `workers` CPUs or the cluster at `address`."""

    def __init__(self, workers: int, address: str | None = None) -> None:
        address = address or os.environ.get("RAY_ADDRESS") or None
        self._temp_dir = None
        if address is not None:
            _check_reachable(address)
        if address is None or _loopback(address):
            # This machine alone: Ray takes its node address to be the loopback one (every server
            # binds 127.0.0.1, a driver finds a loopback cluster's raylet) only when told it is
            # no cluster. Read when ray is imported, so set first.
            os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        import ray

        self._ray = ray  # before init: _cleanup() needs it
        python_path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
        options = dict(logging_level=logging.ERROR, log_to_driver=False,
                       runtime_env={"env_vars": {"PYTHONPATH": python_path}})
        if address is None:
            self._temp_dir = tempfile.mkdtemp(prefix="ewh-ray-")
            options.update(num_cpus=max(1, workers), include_dashboard=False, _temp_dir=self._temp_dir)
        try:
            ray.init(address=address, **options)
        except BaseException:
            self._cleanup()
            raise
        self._remote: dict[Callable, Any] = {}
        self._pending: list = []
        self._interrupted = threading.Event()

    def submit(self, fn: Callable, *args: Any) -> None:
        self._check_interrupt()
        if fn not in self._remote:
            self._remote[fn] = self._ray.remote(num_cpus=1, max_retries=MAX_RETRIES)(fn)
        self._pending.append(self._remote[fn].remote(*args))

    def as_completed(self) -> Iterator[Any]:
        while self._pending:
            self._check_interrupt()
            done, self._pending = self._ray.wait(self._pending, num_returns=1, timeout=POLL_S)
            if done:
                yield self._ray.get(done[0])

    def __enter__(self) -> RayExecutor:
        self._watch_ctrl_c()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            for ref in self._pending:  # an interrupted or failed study: stop the other jobs too
                self._ray.cancel(ref, force=True)
        finally:
            try:
                self._cleanup()
            finally:
                self._unwatch_ctrl_c()
        if exc_type is None:
            self._check_interrupt()  # a Ctrl-C after the last job still stops what follows

    def _cleanup(self) -> None:
        try:
            if self._ray.is_initialized():
                self._ray.shutdown()
        finally:
            if self._temp_dir is not None:
                shutil.rmtree(self._temp_dir, ignore_errors=True)


def _loopback(address: str) -> bool:
    """Whether a Ray address (HOST:PORT) is this machine's loopback interface."""
    host = address.rpartition(":")[0] or address
    return host == "localhost" or host.startswith("127.")


def make_executor(name: str, workers: int, address: str | None = None) -> LocalExecutor | RayExecutor:
    """The executor `name` (EXECUTORS) with `workers` processes (CPUs); `address`: Ray only."""
    if name == "local":
        if address:
            raise ValueError("--address joins a Ray cluster: it needs --executor ray")
        return LocalExecutor(workers)
    if name == "ray":
        return RayExecutor(workers, address)
    raise ValueError(f"unknown executor {name!r}; known: {', '.join(EXECUTORS)}")
