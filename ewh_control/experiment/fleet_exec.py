"""Where the fleet's chunks run: in local worker processes, or as Ray tasks (one machine or a
cluster). Both take a picklable function and its argument tuples and yield the results as they
finish; the caller orders them, so the numbers never depend on the executor.

The seam: `open_executor(name, address)` gives an object with `map(fn, args)` and `close()`;
a shared executor module (issue #25 part 1) can replace this one behind the same two calls.
"""

from __future__ import annotations

import os
import signal
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context
from pathlib import Path

EXECUTORS = ("local", "ray")
ROOT = Path(__file__).resolve().parents[2]  # the checkout: ewh_control, ewh_sim, tariff_monitor
LOOPBACK_ONLY = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"  # "0": ray_constants.ENABLE_RAY_CLUSTER off


def _ignore_sigint() -> None:
    """Workers leave Ctrl-C to the driver, which stops them (no traceback per worker)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class LocalExecutor:
    """A pool of `workers` processes (one per core by default); one worker runs in-process."""

    def __init__(self, workers: int | None = None):
        self.workers = workers or os.cpu_count() or 1
        self._pool = None
        if self.workers > 1:
            self._pool = ProcessPoolExecutor(self.workers, mp_context=get_context("spawn"),
                                             initializer=_ignore_sigint)

    def map(self, fn, args_list):
        if self._pool is None:
            for args in args_list:
                yield fn(*args)
            return
        pending = {self._pool.submit(fn, *args) for args in args_list}
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    yield future.result()
        finally:
            for future in pending:
                future.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class RayExecutor:
    """Ray tasks: without an address (nor RAY_ADDRESS) a local Ray instance sized to the machine,
    bound to 127.0.0.1 without a dashboard; with one, the existing cluster at that address (its
    nodes need this checkout and its venv at the same path: docs/scale.md)."""

    def __init__(self, address: str | None = None):
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage report over the network
        address = address or os.environ.get("RAY_ADDRESS") or None
        if address is None or address.rsplit(":", 1)[0] in ("127.0.0.1", "localhost"):
            # Ray's switch for a single-node instance: every server on the loopback (127.0.0.1),
            # not on all interfaces, and a loopback address kept as it is (not resolved to the
            # machine's outer address); read when ray is imported, so set before.
            os.environ[LOOPBACK_ONLY] = "0"
        import ray

        self._ray = ray
        options = dict(include_dashboard=False, log_to_driver=False, configure_logging=False,
                       runtime_env={"env_vars": {"PYTHONPATH": str(ROOT)}})
        if address is None:
            ray.init(num_cpus=os.cpu_count(), **options)
        else:
            ray.init(address=address, **options)

    def map(self, fn, args_list):
        ray = self._ray
        task = ray.remote(num_cpus=1, max_retries=3)(fn)
        pending = [task.remote(*args) for args in args_list]
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield ray.get(done[0])
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    def close(self) -> None:
        self._ray.shutdown()


def open_executor(name: str, address: str | None = None, workers: int | None = None):
    if name == "local":
        return LocalExecutor(workers)
    if name == "ray":
        return RayExecutor(address)
    raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, got {name!r}")
