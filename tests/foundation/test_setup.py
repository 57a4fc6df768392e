"""The set-up is incremental: run again with nothing changed, it rebuilds nothing."""

import os
import subprocess

import pytest
from pathlib import Path

WORKSPACE = Path(os.environ["AMB_WORKSPACE"])


def test_second_setup_run_skips_every_stage():
    done = subprocess.run(["bash", str(WORKSPACE / "scripts" / "setup.sh")], capture_output=True,
                          text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    assert "venv up to date" in done.stdout
    assert "workspace up to date" in done.stdout, "an unchanged tree triggered a colcon build"


def test_wheel_cmake_files_no_longer_name_the_build_machine():
    venv_share = WORKSPACE / ".venv" / "share"
    if not (WORKSPACE / ".venv" / ".amb-requirements.sha256").read_text().strip().endswith("wheels"):
        pytest.skip("built on a system Jazzy: no wheel files to repair")
    stale = [p for p in venv_share.rglob("*.cmake") if "/opt/python/cp311-cp311" in p.read_text()]
    assert not stale, f"unrepaired CMake files: {stale[:3]}"
