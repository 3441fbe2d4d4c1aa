"""Test session setup: DDS on loopback and a distinct ROS_DOMAIN_ID for this run (and each test).

The domain of a run is derived from the process id, so that two test runs on one machine (or a test
run beside a demo) do not hear each other; each graph test takes the next id of the run's block.
"""
from __future__ import annotations

import atexit
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from bringup_scripts.testing import next_domain
from swarm_ros import dds

REPO = Path(__file__).resolve().parents[1]
# Compiled batch kernels (formation_core/batch_kernel.py) are built afresh by each test run, in a
# directory of its own: the user's cache is neither read nor filled, and building is tested.
_KERNELS = tempfile.mkdtemp(prefix="swarm-kernels-")
os.environ["SWARM_KERNEL_CACHE"] = _KERNELS
atexit.register(shutil.rmtree, _KERNELS, ignore_errors=True)
# Domains are split in blocks of 10: a run owns one block for its graph tests.
_BLOCK = dds.test_domains(os.getpid())
dds.configure(_BLOCK[0])


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--runslow", action="store_true", help="also run tests marked slow")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def domain_id() -> int:
    """A ROS domain of this test run's own block, for one graph test."""
    return next_domain()


@pytest.fixture
def second_domain_id(domain_id: int) -> int:
    """Another domain of the block, for a test that runs two graphs side by side."""
    return next_domain()


def swarm(*args: str, domain: int, timeout: float = 300.0, **kwargs) -> subprocess.CompletedProcess:
    """Run the ``swarm`` CLI in a subprocess with DDS on loopback, bounded in time."""
    return subprocess.run(
        [sys.executable, "-m", "bringup_scripts.cli", *args],
        env=dds.environment(domain), cwd=REPO, capture_output=True, text=True, timeout=timeout,
        **kwargs,
    )
