"""DDS-Security (SROS2 enclaves) is not in this build, and the project says so instead of faking it.

docs/security.md has the evidence. These tests re-check it on the installed wheels, so that a
wheel that gains security fails here (and the secure mode can then be built), and check that the
launcher refuses a request for security with one line instead of running unsecured.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO

from swarm_ros import dds

PREFIX = Path(sys.prefix)  # the venv: the ros-jazzy-* wheels put lib/ and include/ there
FASTRTPS_CONFIG = PREFIX / "include" / "fastrtps" / "config.h"
LIBFASTRTPS = PREFIX / "lib" / "libfastrtps.so"
LIBRMW_SHARED = PREFIX / "lib" / "librmw_fastrtps_shared_cpp.so"
NO_SECURITY_RMW = b"This Fast DDS version doesn't have the security libraries"

# One node with whatever ROS_SECURITY_* the environment says; prints what happened, one line.
NODE_PROBE = """
import rclpy
from rclpy.context import Context
context = Context()
rclpy.init(context=context)
try:
    node = rclpy.create_node("security_probe", context=context)
    print("NODE CREATED")
    node.destroy_node()
except Exception as exc:
    print("REFUSED", " ".join(str(exc).split()))
finally:
    rclpy.try_shutdown(context=context)
"""


def _installed(path: Path) -> Path:
    if not path.exists():
        pytest.fail(f"{path} not found: the wheels' layout changed, re-check docs/security.md")
    return path


def test_fast_dds_is_built_without_security() -> None:
    config = _installed(FASTRTPS_CONFIG).read_text()
    assert "#define HAVE_SECURITY 0" in config, (
        f"{FASTRTPS_CONFIG} no longer says HAVE_SECURITY 0: this Fast DDS may have DDS-Security, "
        "docs/security.md is stale and a secure mode can be built")
    library = _installed(LIBFASTRTPS).resolve().read_bytes()
    # the builtin plugins' names are compiled in only with SECURITY=ON
    for plugin in (b"builtin.PKI-DH", b"builtin.AES-GCM-GMAC", b"builtin.Access-Permissions"):
        assert plugin not in library, plugin
    # the #else branch of HAVE_SECURITY in ParticipantProxyData
    assert b"Received PID_IDENTITY_TOKEN but security is disabled" in library


def test_rmw_is_built_without_security() -> None:
    # the #else branch of HAVE_SECURITY in rmw_fastrtps_shared_cpp's create_participant
    assert NO_SECURITY_RMW in _installed(LIBRMW_SHARED).read_bytes()


def _keystore(root: Path, enclave: str = "swarm") -> Path:
    """A keystore layout with one (empty) enclave: rcl only checks that its folder exists, and this
    rmw refuses before it reads any file in it."""
    (root / "enclaves" / enclave).mkdir(parents=True)
    return root


def _probe(domain: int, security: dict[str, str]) -> str:
    env = {**dds.environment(domain), **security}  # plain rclpy below: dds.py does not see these
    proc = subprocess.run([sys.executable, "-c", NODE_PROBE], env=env, cwd=REPO, capture_output=True,
                          text=True, timeout=120)
    lines = [line for line in proc.stdout.splitlines() if line.startswith(("NODE CREATED", "REFUSED"))]
    assert lines, f"the probe said nothing (exit {proc.returncode}): {proc.stderr[-2000:]}"
    return lines[-1]


@pytest.mark.graph
@pytest.mark.parametrize("strategy", ["Enforce", "Permissive"])
def test_a_secure_participant_cannot_be_created(domain_id: int, tmp_path: Path, strategy: str) -> None:
    said = _probe(domain_id, {"ROS_SECURITY_KEYSTORE": str(_keystore(tmp_path)),
                              "ROS_SECURITY_ENABLE": "true", "ROS_SECURITY_STRATEGY": strategy,
                              "ROS_SECURITY_ENCLAVE_OVERRIDE": "/swarm"})
    assert said.startswith("REFUSED"), said
    assert NO_SECURITY_RMW.decode() in said


@pytest.mark.graph
def test_permissive_without_an_enclave_runs_unsecured(domain_id: int, tmp_path: Path) -> None:
    """Why the launcher refuses ROS_SECURITY_ENABLE=true: this combination silently runs in clear."""
    said = _probe(domain_id, {"ROS_SECURITY_KEYSTORE": str(_keystore(tmp_path)),
                              "ROS_SECURITY_ENABLE": "true", "ROS_SECURITY_STRATEGY": "Permissive",
                              "ROS_SECURITY_ENCLAVE_OVERRIDE": "/not_there"})
    assert said == "NODE CREATED", said


@pytest.mark.graph
@pytest.mark.parametrize("asked", [{dds.SECURITY_VARIABLE: "keystore"}, {"ROS_SECURITY_ENABLE": "true"}])
def test_dds_environment_refuses_security(asked: dict[str, str]) -> None:
    with pytest.raises(dds.DdsConfigError, match="DDS-Security is not available.*docs/security.md"):
        dds.environment(1, base=asked)
    dds.environment(1, base={"ROS_SECURITY_ENABLE": "false"})  # only a real request is refused


@pytest.mark.graph
@pytest.mark.parametrize("variable", [dds.SECURITY_VARIABLE, "ROS_SECURITY_ENABLE"])
def test_launcher_refuses_security_with_one_line(domain_id: int, tmp_path: Path, variable: str) -> None:
    env = dds.environment(domain_id)
    env[variable] = str(_keystore(tmp_path)) if variable == dds.SECURITY_VARIABLE else "true"
    proc = subprocess.run([sys.executable, "-m", "bringup_scripts.cli", "run", "triangle.yaml",
                           "--lockstep", "--duration", "1", "--out", str(tmp_path / "runs")],
                          env=env, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("swarm: error: "), proc.stderr
    assert variable in lines[0] and "docs/security.md" in lines[0]
    assert not (tmp_path / "runs").exists(), "a refused run must not start"
