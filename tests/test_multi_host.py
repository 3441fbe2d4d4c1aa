"""Issue 5: one swarm spread over two hosts, each its own bringup (own process tree, own bag).

Two network namespaces stand in for two machines: each has only ``lo`` and one end of a veth
pair (10.77.0.1 <-> 10.77.0.2), so DDS stays inside them and can cross only over that link.
Each side runs with the profile ``swarm_ros.dds.peers_profile`` writes for it (UDP on its own
address, the other host as unicast initial peer, no shared memory: the two sides must talk over
the "network", as real hosts do). Host A runs the leader and owns the clock; host B runs the
followers on A's clock.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import REPO, swarm

from bringup_scripts.bags.reader import bag_message_counts, read_raw
from swarm_ros import convert, dds

ADDRESSES = ("10.77.0.1", "10.77.0.2")


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True)


@pytest.fixture
def two_hosts():
    """Two network namespaces joined by a veth pair, both ends up; yields their names."""
    with _namespaces(both_up=True) as (names, _):
        yield names


@pytest.fixture
def no_carrier_yet():
    """As ``two_hosts``, but host A's end of the link is still down, so host B's has no carrier:
    yields the names and a function that brings A's end up."""
    with _namespaces(both_up=False) as made:
        yield made


@contextlib.contextmanager
def _namespaces(both_up: bool):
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
            for step in (("addr", "add", f"{addr}/24", "dev", dev), ("link", "set", "lo", "up")):
                r = _ip("-n", name, *step)
                assert r.returncode == 0, r.stderr
        r = _ip("-n", names[1], "link", "set", vb, "up")
        assert r.returncode == 0, r.stderr

        def bring_up_a() -> None:
            r = _ip("-n", names[0], "link", "set", va, "up")
            assert r.returncode == 0, r.stderr

        if both_up:
            bring_up_a()
            # the kernel reports the carrier of a new veth up to a second later; the bringups
            # would wait for it themselves (swarm_ros.dds.await_interfaces), the test does not
            # rely on that
            for name, dev in ((names[0], va), (names[1], vb)):
                _await_carrier(name, dev)
        yield names, bring_up_a
    finally:
        for name in made:
            _ip("netns", "del", name)


def _carrier(netns: str, dev: str) -> bool:
    shown = _ip("-n", netns, "-o", "link", "show", "dev", dev).stdout
    return "LOWER_UP" in shown and "NO-CARRIER" not in shown


def _await_carrier(netns: str, dev: str, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not _carrier(netns, dev):
        assert time.monotonic() < deadline, f"{dev} in {netns} has no carrier after {timeout_s} s"
        time.sleep(0.05)


def _udp_counters(netns: str) -> dict[str, int]:
    """The UDP counters of a namespace (/proc/net/snmp: a header line, then the values)."""
    snmp = subprocess.run(["ip", "netns", "exec", netns, "cat", "/proc/net/snmp"],
                          capture_output=True, text=True, check=True).stdout
    names, values = [line.split()[1:] for line in snmp.splitlines() if line.startswith("Udp:")]
    return dict(zip(names, map(int, values), strict=True))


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


@pytest.mark.graph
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
    # the profile's 4 MiB socket buffers: with the OS default, 10-369 datagrams a run overflowed
    # the receive buffers of host A, and now and then a sample was lost for good
    for ns in (host_a, host_b):
        assert _udp_counters(ns)["RcvbufErrors"] == 0, ns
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
    # the clock started once each side's writers were matched to the other's readers: the
    # followers heard the leader from the first ticks (without the handshake, up to 3.8 s late;
    # a follower's first formation error comes once its observer has an estimate, a tick a hop)
    assert "swarm: the other bringups are ready" in leader.stderr, leader.stderr[-2000:]
    first: dict[str, int | None] = {}  # header stamps: the log time is when B's recorder got it
    for msg in read_raw(tmp_path / "host_b", [f"/{f}/formation_error" for f in b["followers"]]):
        first.setdefault(msg.topic, convert.raw_stamp_ns(msg.data))
    stamps = [t for t in first.values() if t is not None]
    assert len(stamps) == 3 and max(stamps) <= 0.1e9, first


@pytest.mark.graph
def test_dds_profile_refuses_a_bad_address_in_one_line(domain_id: int) -> None:
    made = swarm("dds-profile", "--interface", "10.0.0.1", "--peers", "10.0.0.2,host-b",
                 domain=domain_id)
    assert made.returncode == 2
    assert made.stderr.strip() == "swarm: error: not an IPv4 address: 'host-b'"


LEADER_ALONE = [sys.executable, "-m", "bringup_scripts.cli", "run", "leader.yaml", "--duration",
                "2", "--json", "--lockstep"]


@pytest.mark.graph
def test_a_bringup_waits_for_its_link_to_come_up(no_carrier_yet, tmp_path: Path,
                                                 domain_id: int) -> None:
    # Fast DDS picks its interfaces when a participant is created: one created while the link
    # has no carrier would stay deaf after it comes up. The bringup waits for the link instead.
    (_, host_b), bring_up_a = no_carrier_yet
    run = subprocess.Popen(["ip", "netns", "exec", host_b, *LEADER_ALONE, "--out", str(tmp_path)],
                           env=host_env(tmp_path, 1, domain_id), cwd=REPO,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert run.stderr is not None
    first = run.stderr.readline()
    assert first.startswith(f"swarm: waiting up to 10 s for {ADDRESSES[1]} (vb"), first
    assert "down or no carrier" in first
    bring_up_a()
    out, err = run.communicate(timeout=120)
    assert run.returncode == 0, err[-2000:]
    assert "filtered out" not in err  # Fast DDS's own complaint of a deaf participant
    assert json.loads(out)["robots"] == ["leader"]


@pytest.mark.graph
def test_a_bringup_whose_link_never_comes_up_fails_in_one_line(no_carrier_yet, tmp_path: Path,
                                                               domain_id: int) -> None:
    (_, host_b), _ = no_carrier_yet
    run = subprocess.run(["ip", "netns", "exec", host_b, *LEADER_ALONE, "--out", str(tmp_path)],
                         env=host_env(tmp_path, 1, domain_id), cwd=REPO, capture_output=True,
                         text=True, timeout=60)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 2, run.stderr  # the waiting line, then the error
    assert lines[1].startswith(f"swarm: error: {ADDRESSES[1]} (vb"), lines[1]
    assert "after 10 s: DDS would hear nothing" in lines[1]


@pytest.mark.graph
def test_a_bringup_without_the_rest_of_its_swarm_starts_after_its_peers_timeout(
        tmp_path: Path, domain_id: int) -> None:
    # the leader's bringup owns the clock; no bringup of the followers ever announces itself
    run = swarm("run", "triangle.yaml", "--robots", "leader", "--lockstep", "--duration", "2",
                "--peers-timeout", "1", "--json", "--out", str(tmp_path), "--name", "alone",
                domain=domain_id, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    assert ("swarm: no bringup announced f1, f2, f3 as ready within 1 s: starting the clock "
            "without them, and not waiting for their answers") in run.stderr
    assert "did not answer" not in run.stderr  # lockstep did not wait for the absent followers
    assert json.loads(run.stdout)["robots"] == ["leader"]
    counts = bag_message_counts(tmp_path / "alone")
    assert counts["/clock"] == 101 and counts["/leader/cmd_vel"] == 101, counts
