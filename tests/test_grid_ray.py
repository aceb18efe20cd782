"""The experiment grid on Ray (issue #25): the quick preset, started on a local Ray instance and
stopped by Ctrl-C, then resumed on a simulated 2-node cluster (`--address`) with a worker killed
mid-training, gives the local executor's runs.csv row for row (timing columns aside).

The optimum and its bound are solved under wall-clock time limits (HiGHS), so a re-solve on a
loaded machine may end at another bound; the Ray grid starts from the local grid's optimum cache
(input-hashed, as a rerun would), and every other job is recomputed on Ray.
"""

import csv
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from ewh_control.experiment.grid import OPTIMUM_DIR

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
TIMING = {"solve_cpu_s", "decision_cpu_ms_median", "decision_cpu_ms_p99"}  # CPU seconds: vary


def rows_without_timing(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


def processes_with(marker: str) -> dict[int, str]:
    """pid -> title of every process whose environment holds `marker` (Ray's daemons and
    workers inherit the test's private temp folder in TMPDIR / RAY_TMPDIR)."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if marker.encode() in (entry / "environ").read_bytes():
                found[int(entry.name)] = (entry / "cmdline").read_bytes().split(b"\0")[0].decode()
        except OSError:  # gone, or not ours
            continue
    return found


LOOPBACK = ("0100007F", "00000000000000000000000001000000", "0000000000000000FFFF00000100007F")


def listening_beyond_loopback(pids) -> list[str]:
    """TCP sockets of `pids` that listen on an address other than 127.0.0.1 / ::1."""
    inodes = set()
    for pid in pids:
        try:
            inodes |= {os.readlink(fd)[8:-1] for fd in Path(f"/proc/{pid}/fd").iterdir()
                       if os.readlink(fd).startswith("socket:[")}
        except OSError:  # gone
            continue
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            cols = line.split()
            address, state, inode = cols[1], cols[3], cols[9]
            if state == "0A" and inode in inodes and address.split(":")[0] not in LOOPBACK:
                found.append(address)
    return found


def wait_until(predicate, timeout_s: float, what: str, proc: subprocess.Popen, log: Path):
    """Poll `predicate` until it returns something true; fail if `proc` exits first."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if result := predicate():
            return result
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"the grid exited ({proc.returncode}) before {what}:\n{log.read_text()[-3000:]}")
        time.sleep(0.2)
    pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}")


def fingerprints(paths: list[Path]) -> dict[Path, tuple[int, bytes]]:
    return {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in paths}


def test_ray_grid_through_ctrl_c_resume_and_a_killed_worker_gives_the_local_rows(quick_grid, tmp_path,
                                                                                  monkeypatch):
    local_out, local_work, _ = quick_grid
    work = tmp_path / "work"
    shutil.copytree(local_work / OPTIMUM_DIR, work / OPTIMUM_DIR)
    ray_tmp = tempfile.mkdtemp(prefix="rg", dir="/tmp")  # short: Ray's socket paths have 107 bytes
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env["TMPDIR"] = ray_tmp

    def grid(out: str, *extra: str) -> tuple[subprocess.Popen, Path]:
        log = tmp_path / f"{out}.log"
        cmd = [sys.executable, "-m", "ewh_control.experiment.grid", "--preset", "quick", "--executor", "ray",
               "--jobs", "2", "--work", str(work), "--out", str(tmp_path / out), *extra]
        with open(log, "w") as f:  # its own session: Ctrl-C signals a terminal's whole foreground group
            return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=f, stderr=subprocess.STDOUT,
                                    start_new_session=True), log

    procs, cluster = [], None
    try:
        # 1. A local Ray instance; Ctrl-C once the baselines are done, the trainers still at work.
        first, log = grid("out1")
        procs.append(first)
        baselines = lambda: list(work.glob("baselines-*.npz"))  # noqa: E731
        # the baselines take seconds, the trainers (started beside them) tens of seconds
        wait_until(baselines, 600, "the baselines", first, log)
        finished = fingerprints(baselines())
        ours = processes_with(ray_tmp)
        assert any(title.startswith("ray::") for title in ours.values())
        assert listening_beyond_loopback(ours) == []
        os.killpg(first.pid, signal.SIGINT)
        assert first.wait(timeout=120) == 130, log.read_text()[-3000:]
        text = log.read_text()
        assert "interrupted" in text and "Traceback" not in text, text[-3000:]
        wait_until(lambda: not processes_with(ray_tmp), 60, "Ray's processes to end", None, log)
        assert [p for p in os.listdir(ray_tmp) if p.startswith("ewh-ray-")] == []  # its session folder too

        # 2. Resume on a simulated cluster of two 1-CPU nodes; SIGKILL a worker mid-training.
        from ray.cluster_utils import Cluster

        monkeypatch.setenv("RAY_TMPDIR", ray_tmp)  # the cluster's session folder, and our marker
        node = {"num_cpus": 1, "node_ip_address": "127.0.0.1"}
        cluster = Cluster(initialize_head=True, head_node_args={**node, "include_dashboard": False})
        cluster.add_node(**node)
        cluster.wait_for_nodes()
        second, log = grid("out2", "--address", cluster.address)
        procs.append(second)

        def trainer() -> int | None:
            return next((pid for pid, title in processes_with(ray_tmp).items() if title == "ray::_train_job"), None)

        victim = wait_until(trainer, 600, "a worker running a training job", second, log)
        assert listening_beyond_loopback(processes_with(ray_tmp)) == []
        os.kill(victim, signal.SIGKILL)
        assert second.wait(timeout=1200) == 0, log.read_text()[-3000:]  # Ray ran that task again
        assert victim not in processes_with(ray_tmp)

        assert rows_without_timing(tmp_path / "out2" / "runs.csv") == rows_without_timing(local_out / "runs.csv")
        assert fingerprints(list(finished)) == finished  # what the first run finished was reused
    finally:
        for proc in procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        if cluster is not None:
            cluster.shutdown()
        for pid in processes_with(ray_tmp):
            os.kill(pid, signal.SIGKILL)
        shutil.rmtree(ray_tmp, ignore_errors=True)
