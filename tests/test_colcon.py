"""`colcon build` of the repo yields what `ros2 run ewh_control agent` resolves."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_FILES = ["package.xml", "setup.py", "setup.cfg", "resource", "ewh_control", "ewh_sim",
                 "tariff_monitor", "msg_schemas", "config", "launch"]


def test_colcon_build_installs_the_ros_executables(tmp_path):
    src = tmp_path / "ws" / "src" / "ewh_control"
    src.mkdir(parents=True)
    for name in PACKAGE_FILES:
        copy = shutil.copytree if (ROOT / name).is_dir() else shutil.copy
        copy(ROOT / name, src / name)
    colcon = Path(sys.executable).parent / "colcon"
    subprocess.run([str(colcon), "build"], cwd=tmp_path / "ws", check=True, capture_output=True,
                   timeout=300)
    install = tmp_path / "ws" / "install" / "ewh_control"
    for exe in ("agent", "plant", "playback", "tariff_monitor", "simulate"):
        assert os.access(install / "lib" / "ewh_control" / exe, os.X_OK), exe
    assert (install / "share" / "ament_index" / "resource_index" / "packages" / "ewh_control").is_file()
    assert (install / "share" / "ewh_control" / "package.xml").is_file()
    site = next(install.glob("lib/python3*/site-packages"))
    assert (site / "ewh_sim" / "data" / "house1.npz").is_file()        # shipped datasets
    assert (site / "ewh_control" / "hardware" / "config" / "shelly_plus_1pm.yaml").is_file()
    assert (site / "msg_schemas" / "fastdds.xml").is_file()             # the nodes' Fast DDS profile
    for name in ("config/simulation.yaml", "config/real_heater.yaml", "launch/simulation.launch.py"):
        assert (install / "share" / "ewh_control" / name).is_file(), name
    for exe in ("recorder", "replay", "analyze", "mqtt_bridge", "p1_reader", "foxglove", "virtual_heater"):
        assert os.access(install / "lib" / "ewh_control" / exe, os.X_OK), exe
    # the installed agent runs from the install space (here: refusing a bad parameter)
    env = dict(os.environ, PYTHONPATH=str(site))
    out = subprocess.run([str(install / "lib" / "ewh_control" / "agent"), "--ros-args", "-p",
                          "controller:=nope"], capture_output=True, text=True, env=env, timeout=60,
                         cwd=tmp_path)
    assert out.returncode == 2 and "controller" in out.stderr, out.stderr
    # the compiled tank step runs from the install space (numba compiles or loads its cache there)
    step = ("from ewh_sim.tank import TwoLayerTank; import ewh_sim.tank_kernel as k; "
            "t = TwoLayerTank(check_energy=True); r = t.step(1, 5.0); print(k.__file__, r.e_el_j[0])")
    out = subprocess.run([sys.executable, "-c", step], capture_output=True, text=True, env=env,
                         timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith(str(site)) and out.stdout.split()[1] == str(2400.0 * 900), out.stdout
