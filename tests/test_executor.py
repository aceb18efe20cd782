"""The executors' one interface (ewh_control.experiment.executor): every job's result as jobs
finish, a job's exception raised to the caller as its own type, and Ctrl-C stopping running jobs.
The grid through both executors is tests/test_experiment.py's."""

import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import pytest

from ewh_control.experiment.executor import make_executor

ROOT = Path(__file__).resolve().parents[1]


def check_results_and_errors(name: str) -> None:
    """Jobs are module-level Python functions (as the grid's): statistics' are."""
    with make_executor(name, workers=2) as pool:
        for n in range(6):
            pool.submit(statistics.median, [n, 10 * n, 100 * n])
        assert sorted(pool.as_completed()) == [0, 10, 20, 30, 40, 50]
    with pytest.raises(statistics.StatisticsError, match="no median for empty data"):
        with make_executor(name, workers=2) as pool:
            pool.submit(statistics.median, [1])
            pool.submit(statistics.median, [])
            list(pool.as_completed())


def test_local_executor_gives_every_result_and_raises_a_jobs_error():
    check_results_and_errors("local")


@pytest.mark.slow
def test_ray_executor_gives_every_result_raises_a_jobs_error_and_leaves_nothing(monkeypatch):
    ray_tmp = tempfile.mkdtemp(prefix="rg", dir="/tmp")  # short: Ray's socket paths have 107 bytes
    monkeypatch.setattr(tempfile, "tempdir", ray_tmp)   # where the executor makes Ray's session folder
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    try:
        check_results_and_errors("ray")
        assert os.listdir(ray_tmp) == []
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)


def test_a_ctrl_c_inside_the_block_stops_at_the_executors_next_call_and_the_handler_comes_back():
    """The signal itself only sets a flag (raised there, inside concurrent.futures' wait, it could
    leave a future's lock held and hang the exit); the next submit raises KeyboardInterrupt."""
    before = signal.getsignal(signal.SIGINT)
    reached = submitted = False
    with pytest.raises(KeyboardInterrupt):
        with make_executor("local", 1) as pool:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.2)   # the handler has run by now: nothing raised here
            reached = True
            pool.submit(abs, -1)
            submitted = True
    assert reached and not submitted
    assert signal.getsignal(signal.SIGINT) is before


def test_address_without_ray_is_refused():
    with pytest.raises(ValueError, match="--address joins a Ray cluster"):
        make_executor("local", workers=1, address="127.0.0.1:6379")


def test_an_address_nobody_listens_on_is_one_line_and_exit_2(tmp_path):
    with socket.socket() as s:  # a port just free: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = subprocess.run([sys.executable, "-m", "ewh_control.experiment.grid", "--preset", "quick",
                          "--executor", "ray", "--address", f"127.0.0.1:{port}", "--work", str(tmp_path / "w"),
                          "--out", str(tmp_path / "o")], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines()[-1].startswith(f"error: --address 127.0.0.1:{port}: no Ray cluster")
    assert "Traceback" not in out.stderr  # and at once: Ray alone retries for minutes (the timeout)
    assert not (tmp_path / "o").exists()


DRIVER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from ewh_control.experiment.executor import make_executor

    def job(path):
        Path(path).touch()
        time.sleep(600)

    if __name__ == "__main__":
        try:
            with make_executor("local", workers=2) as pool:
                pool.submit(job, sys.argv[1] + "/a")
                pool.submit(job, sys.argv[1] + "/b")
                list(pool.as_completed())
        except KeyboardInterrupt:
            sys.exit(130)
""")


def children(pid: int) -> set[int]:
    return {int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()}


def test_ctrl_c_stops_the_local_executors_running_jobs_quietly(tmp_path):
    log, script = tmp_path / "driver.log", tmp_path / "driver.py"
    script.write_text(DRIVER)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, (str(ROOT), os.environ.get("PYTHONPATH"))))}
    with open(log, "w") as f:  # its own session: Ctrl-C signals a terminal's whole foreground group
        driver = subprocess.Popen([sys.executable, str(script), str(tmp_path)], env=env, stdout=f,
                                  stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not ((tmp_path / "a").exists() and (tmp_path / "b").exists()):  # both jobs running
            if driver.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"the jobs did not start: {log.read_text()}")
            time.sleep(0.1)
        workers = {p for p in children(driver.pid) if b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes()}
        assert len(workers) == 2, log.read_text()
        os.killpg(driver.pid, signal.SIGINT)
        assert driver.wait(timeout=150) == 130   # not the jobs' 600 s (a loaded machine is slow)
        assert "Traceback" not in log.read_text() and "leaked" not in log.read_text(), log.read_text()
        for pid in workers:
            assert not Path(f"/proc/{pid}").exists() or b"Z" in Path(f"/proc/{pid}/stat").read_bytes().split()[2]
    finally:
        if driver.poll() is None:
            os.killpg(driver.pid, signal.SIGKILL)
            driver.wait()
