"""What a report says about where it was made: the machine (CPU and its vector extensions), the
pinned packages that shape the numbers, and the git commit (versions.json)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path


def cpu_model() -> dict:
    """The CPU's name and vector extensions: OpenBLAS picks its kernels by them, and another
    kernel rounds a product differently, so two machines can part ways on one float's last bit."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return {"cpu": platform.processor() or None, "cpu_simd": None}
    info = dict(line.split(":", 1) for line in lines if ":" in line)
    flags = {k.strip(): v.split() for k, v in info.items()}.get("flags", [])
    model = next((v.strip() for k, v in info.items() if k.strip() == "model name"), None)
    return {"cpu": model, "cpu_simd": [f for f in ("avx512f", "avx2", "fma") if f in flags]}


def software_versions() -> dict:
    """Python, platform, the pinned packages that shape the numbers, and the git commit."""
    packages = ("numpy", "torch", "pvlib", "pandas", "demandlib", "matplotlib", "safetensors",
                "ros-jazzy-rclpy")
    out = {"python": sys.version.split()[0], "platform": platform.platform(),
           "cpu_count": os.cpu_count(), **cpu_model()}
    for p in packages:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = None
    try:
        root = Path(__file__).resolve().parents[1]
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                                text=True, timeout=10)
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10)  # outputs are untracked
        out["git_commit"] = commit.stdout.strip() or None
        out["git_dirty"] = bool(dirty.stdout.strip()) if commit.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        out["git_commit"] = None
    return out
