"""Nothing leaves loopback: a whole swarm run in a network namespace with a fake external interface.

The namespace (tests/tools/netns.py) has ``lo`` and a veth ``ext0`` with an address and the
default route, so a DDS left at its defaults multicasts its discovery out of ``ext0``. Every
packet on every interface is captured while ``swarm run triangle.yaml --lockstep`` runs:

- with the project's DDS environment (``dds.environment``): zero packets off loopback, and every
  socket on a DDS port of the run's domain is bound to 127.0.0.1;
- the control, with the loopback settings replaced by Fast DDS defaults (a user profile with
  builtin transports, ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``): RTPS on ``ext0``, so the capture
  does see a leak when there is one.

Skipped, with the reason, where network namespaces, veth or raw sockets are not to be had.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from conftest import REPO
from tools import netns

from swarm_ros import dds

pytestmark = pytest.mark.graph

# Fast DDS defaults: no transports configured, so the builtin UDPv4 (every interface, multicast).
FAST_DDS_DEFAULTS = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="fast_dds_defaults" is_default_profile="true"><rtps/></participant>
</profiles>
"""


@pytest.fixture(scope="module", autouse=True)
def _namespaces() -> None:
    reason = netns.unavailable()
    if reason is not None:
        pytest.skip(reason)


def dds_ports(domain: int, participants: int = 32) -> set[int]:
    """The well-known RTPS ports of a domain's first ``participants`` participants (RTPS 9.6.1.1:
    PB 7400, DG 250 per domain, PG 2 per participant, offsets d0..d3 = 0, 10, 1, 11). Not the
    whole 250-port block: the extra unicast socket rmw opens on 0.0.0.0 with
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (it sends nothing, see the packet capture) has an
    ephemeral port, which can land in the block of a domain from 102 to 214 (the tests' domains
    are below: swarm_ros/dds.py)."""
    first = 7400 + 250 * domain
    return {first, first + 1} | {first + offset + 2 * k for k in range(participants)
                                 for offset in (10, 11)}


def run_swarm(env: dict[str, str], out: Path) -> netns.Capture:
    cmd = [sys.executable, "-m", "bringup_scripts.cli", "run", "triangle.yaml", "--lockstep",
           "--duration", "3", "--out", str(out), "--name", "run", "--quiet"]
    capture = netns.run_captured(cmd, env, cwd=REPO, timeout=180)
    print(capture.summary())
    assert capture.returncode == 0, capture.stderr[-3000:]
    assert capture.baseline_off_loopback == 0, "the namespace is not quiet before the run"
    assert (out / "run" / "metadata.yaml").is_file(), "the run wrote no bag"
    assert capture.interfaces["lo"].rtps > 0, "no RTPS on loopback: the capture saw no DDS at all"
    return capture


def test_whole_run_sends_nothing_off_loopback(domain_id: int, tmp_path: Path) -> None:
    capture = run_swarm(dds.environment(domain_id), tmp_path)
    leaked = {name: c.samples for name, c in capture.interfaces.items() if name != "lo" and c.packets}
    assert capture.off_loopback == 0, f"packets off loopback: {leaked}"
    on_dds_ports = {(h, p, o) for h, p, o in capture.udp_sockets if p in dds_ports(domain_id)}
    assert on_dds_ports, "no socket on a DDS port of the run's domain: wrong domain?"
    wide = {s for s in on_dds_ports if not s[0].startswith("127.")}
    assert not wide, f"DDS ports bound beyond loopback: {sorted(wide)}"


def test_control_without_loopback_settings_leaks(domain_id: int, tmp_path: Path) -> None:
    profile = tmp_path / "fast_dds_defaults.xml"
    profile.write_text(FAST_DDS_DEFAULTS)
    # the user-profile path of dds.py (multi-host swarms): loopback profile and LOCALHOST gone
    env = dds.environment(domain_id, base={**os.environ, dds.USER_PROFILE_VARIABLE: str(profile),
                                           "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"})
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(profile)
    capture = run_swarm(env, tmp_path)
    ext = capture.interfaces[netns.FAKE_INTERFACE]
    assert ext.outgoing > 0 and ext.rtps > 0, "the capture saw no leak where DDS defaults must leak"
    assert any(h == "0.0.0.0" and p in dds_ports(domain_id) for h, p, _ in capture.udp_sockets)
