"""common + edge alone in a fresh virtual environment: the CLI runs without pinocchio or open3d."""

from __future__ import annotations

import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_edge_installs_alone_and_runs_without_the_extras(tmp_path):
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True, system_site_packages=False).create(env_dir)
    py = env_dir / "bin" / "python"
    pip = subprocess.run(
        [
            str(py),
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            str(ROOT / "common"),
            str(ROOT / "edge"),
        ],
        capture_output=True,
        text=True,
        timeout=540,
    )
    if pip.returncode != 0 and "Could not find a version" in pip.stderr + pip.stdout:
        pytest.skip(f"no package index reachable: {pip.stderr[-300:]}")
    assert pip.returncode == 0, pip.stderr[-2000:]
    for mod in ("open3d", "pinocchio", "matplotlib"):
        r = subprocess.run([str(py), "-c", f"import {mod}"], capture_output=True, text=True)
        assert r.returncode != 0, f"{mod} should not be installed by plantnbv-edge alone"
    exe = env_dir / "bin" / "plantnbv-edge"
    for args in ([], ["run"], ["filter"], ["snapshot"]):
        r = subprocess.run([str(exe), *args, "--help"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert "usage: plantnbv-edge" in r.stdout
    # the core works there: filter a frame file
    code = (
        "import numpy as np, subprocess, sys;"
        "d=np.full((50,60),0.3,np.float32); d[:,30:]=0.6; d[:,30]=0.4;"
        "K=np.array([[60.,0,30],[0,60,25],[0,0,1]]);"
        f"np.savez('{tmp_path}/in.npz', depth_m=d, amplitude=np.ones_like(d), K=K,"
        " T_world_camera=np.eye(4))"
    )
    subprocess.run([str(py), "-c", code], check=True, timeout=60)
    r = subprocess.run(
        [str(exe), "filter", str(tmp_path / "in.npz"), "-o", str(tmp_path / "out.npz"), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert '"jump_edge": 50' in r.stdout
    # choosing the simulator says which extra to install, without a traceback
    r = subprocess.run(
        [str(exe), "snapshot", "--scene", "occlusion", "-o", str(tmp_path / "s.npz")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "plantnbv-edge[sim]" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run(
        [str(exe), "run", "--camera", "sim", "--listen", "tcp/127.0.0.1:0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "plantnbv-edge[sim]" in r.stderr and "Traceback" not in r.stderr
    assert sys.version_info >= (3, 11)
