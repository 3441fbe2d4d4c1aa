"""Issue 5: one swarm spread over two hosts, each its own bringup (own process tree, own bag).

Two network namespaces stand in for two machines: each has only ``lo`` and one end of a veth
pair (10.77.0.1 <-> 10.77.0.2), so DDS stays inside them and can cross only over that link.
Each side runs with the profile ``swarm_ros.dds.peers_profile`` writes for it (UDP on its own
address, the other host as unicast initial peer, no shared memory: the two sides must talk over
the "network", as real hosts do). Host A runs the leader and owns the clock; host B runs the
followers on A's clock.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import REPO, swarm

from swarm_ros import dds

ADDRESSES = ("10.77.0.1", "10.77.0.2")


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True)


@pytest.fixture
def two_hosts():
    """Two network namespaces joined by a veth pair; yields their names."""
    if shutil.which("ip") is None or os.geteuid() != 0:
        pytest.skip("needs root and iproute2 for network namespaces")
    tag = f"{os.getpid() % 100000}"
    names = (f"swarmA{tag}", f"swarmB{tag}")
    made = []
    try:
        for name in names:
            if _ip("netns", "add", name).returncode != 0:
                pytest.skip("cannot create network namespaces here")
            made.append(name)
        va, vb = f"va{tag}", f"vb{tag}"
        steps = [
            ("link", "add", va, "netns", names[0], "type", "veth", "peer", "name", vb,
             "netns", names[1]),
        ]
        for step in steps:
            r = _ip(*step)
            assert r.returncode == 0, r.stderr
        for name, dev, addr in ((names[0], va, ADDRESSES[0]), (names[1], vb, ADDRESSES[1])):
            for step in (("addr", "add", f"{addr}/24", "dev", dev), ("link", "set", dev, "up"),
                         ("link", "set", "lo", "up")):
                r = _ip("-n", name, *step)
                assert r.returncode == 0, r.stderr
        yield names
    finally:
        for name in made:
            _ip("netns", "del", name)


def host_env(tmp_path: Path, side: int, domain: int) -> dict[str, str]:
    me, other = ADDRESSES[side], ADDRESSES[1 - side]
    profile = tmp_path / f"host{side}.xml"
    made = swarm("dds-profile", "--interface", me, "--peers", other, "--no-shared-memory",
                 domain=domain)
    assert made.returncode == 0, made.stderr
    profile.write_text(made.stdout)
    base = {k: v for k, v in os.environ.items()
            if k not in ("FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    base[dds.USER_PROFILE_VARIABLE] = str(profile)
    return dds.environment(domain, base)


def test_two_bringups_on_two_hosts_form_one_swarm(two_hosts, tmp_path: Path,
                                                  domain_id: int) -> None:
    host_a, host_b = two_hosts
    cli = [sys.executable, "-m", "bringup_scripts.cli", "run", "triangle.yaml", "--duration", "20",
           "--json"]
    followers = subprocess.Popen(
        ["ip", "netns", "exec", host_b, *cli, "--robots", "f1,f2,f3", "--external-clock",
         "--out", str(tmp_path), "--name", "host_b"],
        env=host_env(tmp_path, 1, domain_id), cwd=REPO, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    leader = None
    try:
        assert followers.stderr is not None
        deadline = time.monotonic() + 90
        seen = []
        for line in followers.stderr:
            seen.append(line)
            if "waiting for the external /clock" in line:
                break
            assert time.monotonic() < deadline and followers.poll() is None, line
        leader = subprocess.run(
            ["ip", "netns", "exec", host_a, *cli, "--robots", "leader", "--lockstep", "--out",
             str(tmp_path),
             "--name", "host_a"],
            env=host_env(tmp_path, 0, domain_id), cwd=REPO, capture_output=True, text=True,
            timeout=180)
        out, err = followers.communicate(timeout=120)
        err = "".join(seen) + err
    finally:
        if followers.poll() is None:
            followers.kill()
            followers.wait()
    assert leader.returncode == 0, leader.stderr[-2000:]
    assert followers.returncode == 0, err[-2000:]
    b = json.loads(out)
    a = json.loads(leader.stdout)
    print("host B (followers) formation RMSE after 10 s:", b["formation_rmse_after_10s_m"],
          "; host A (leader) tracking RMSE after 10 s:", a["leader_rmse_after_10s_m"])
    # each host's bag holds the whole swarm: its own robots and those it heard over the link
    assert a["robots"] == ["f1", "f2", "f3", "leader"] and b["robots"] == a["robots"]
    assert b["followers"] == ["f1", "f2", "f3"]
    assert b["formation_rmse_after_10s_m"] <= 0.1
    for f, obs in b["observer_error"].items():
        assert obs["position_m_rms_after_2s"] <= 0.05, f


def test_dds_profile_refuses_a_bad_address_in_one_line(domain_id: int) -> None:
    made = swarm("dds-profile", "--interface", "10.0.0.1", "--peers", "10.0.0.2,host-b",
                 domain=domain_id)
    assert made.returncode == 2
    assert made.stderr.strip() == "swarm: error: not an IPv4 address: 'host-b'"
