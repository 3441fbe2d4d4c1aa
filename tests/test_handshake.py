"""The pieces of a swarm spread over several bringups that need no network: which interfaces a
DDS profile allows and whether they can carry DDS (swarm_ros.dds), and how a host decides that
the other bringups' readers hear its writers (bringup_scripts.bringup.host._Peers)."""
from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

from bringup_scripts.bringup.host import _Peers, _readers
from swarm_ros import dds


def test_the_allowed_addresses_of_the_shipped_and_the_generated_profiles(tmp_path: Path) -> None:
    assert dds.allowed_addresses(dds.LOOPBACK_PROFILE) == ["127.0.0.1"]
    profile = tmp_path / "host.xml"
    profile.write_text(dds.peers_profile("10.77.0.2", ["10.77.0.1"]))
    assert dds.allowed_addresses(profile) == ["10.77.0.2"]  # the peers are not allowed interfaces
    broken = tmp_path / "broken.xml"
    broken.write_text("<profiles><transport_descriptors>")
    assert dds.allowed_addresses(broken) == []  # Fast DDS itself reports a broken file
    assert dds.allowed_addresses(tmp_path / "missing.xml") == []


def test_loopback_can_carry_dds_and_an_address_nobody_has_cannot() -> None:
    assert dds.interfaces_down(["127.0.0.1"]) == []
    assert dds.interface_states()["127.0.0.1"] == ("lo", True)
    assert dds.interfaces_down(["198.51.100.7"]) == ["198.51.100.7 (no interface has this address)"]


def test_a_profile_whose_only_interface_never_comes_up_is_refused(tmp_path: Path) -> None:
    profile = tmp_path / "host.xml"
    profile.write_text(dds.peers_profile("198.51.100.7", ["198.51.100.8"]))
    said: list[str] = []
    try:
        dds.await_interfaces(profile, wait_s=0.3, say=said.append)
    except dds.DdsConfigError as exc:
        assert str(exc).startswith("198.51.100.7 (no interface has this address) after 0.3 s: "
                                   "DDS would hear nothing")
    else:
        raise AssertionError("a profile with no usable interface was accepted")
    assert said == ["swarm: waiting up to 0.3 s for 198.51.100.7 (no interface has this address): "
                    "the DDS profile (host.xml) allows only 198.51.100.7"]
    dds.await_interfaces(dds.LOOPBACK_PROFILE, wait_s=0.3, say=said.append)  # up: no wait
    assert len(said) == 1


class _Node:
    """What _Peers and _readers use of an rclpy node."""

    def __init__(self, subs: list[str], pubs: dict[str, int]) -> None:
        self.subscriptions = [SimpleNamespace(topic_name=t) for t in subs]
        self.publishers = [SimpleNamespace(topic_name=t, get_subscription_count=lambda n=n: n)
                           for t, n in pubs.items()]
        self.heard = None

    def create_subscription(self, _type, topic, callback, _qos) -> None:
        self.heard = callback


def _announce(node: _Node, **said) -> None:
    node.heard(SimpleNamespace(data=json.dumps(said)))


def test_a_host_is_served_once_every_other_bringup_is_heard_and_its_readers_matched() -> None:
    # our host runs the leader: one of its own nodes reads /leader/odom, so a matched count of 1
    # is only the local reader; the followers' bringup announced 2 readers of /leader/odom
    hub = _Node([], {})
    leader = _Node(["/leader/odom"], {"/leader/odom": 1, "/leader/reference": 0})
    peers = _Peers(hub, "triangle", {"leader"}, {"leader", "f1", "f2"})
    nodes = [hub, leader]
    assert _readers(nodes) == {"/leader/odom": 1}
    assert not peers.serve(nodes, _readers(nodes))  # nobody announced f1, f2
    _announce(hub, topology="other", name="x", robots=["f1", "f2"], readers={})
    _announce(hub, topology="triangle", name="ours", robots=["leader"], readers={"/f1/odom": 9})
    _announce(hub, topology="triangle", name="bad", robots="f1")  # not a list of names
    assert not peers.serve(nodes, _readers(nodes))
    _announce(hub, topology="triangle", name="b", robots=["f1", "f2"],
              readers={"/leader/odom": 2, "/f1/odom": 3})
    assert not peers.serve(nodes, _readers(nodes))  # /leader/odom: 1 matched < 1 local + 2 announced
    leader.publishers[0].get_subscription_count = lambda: 3
    assert peers.serve(nodes, _readers(nodes))
    assert set(peers.readers) == {"b"}  # neither another swarm, nor ours, nor a malformed one


def test_a_replay_does_not_repeat_the_recorded_handshake() -> None:
    from bringup_scripts.bags.replay import ReplayOptions, select_topics

    bag = {"/clock": "rosgraph_msgs/msg/Clock", "/leader/odom": "nav_msgs/msg/Odometry",
           "/swarm/bringups": "std_msgs/msg/String"}
    assert set(select_topics(bag, ReplayOptions())) == {"/clock", "/leader/odom"}
    # only when asked for by its exact name
    assert set(select_topics(bag, ReplayOptions(topics=["/swarm/bringups"]))) == {
        "/swarm/bringups"}
    assert set(select_topics(bag, ReplayOptions(topics=["/*"]))) == {"/clock", "/leader/odom"}


def test_announcements_round_trip_and_refuse_what_is_not_one() -> None:
    from bringup_scripts.bringup import announcements as ann

    data = ann.encode("triangle", "host_b", ["f1", "f2"], {"/leader/odom": 2}, True)
    assert ann.decode(data, "triangle") == ann.Announcement(
        "host_b", frozenset({"f1", "f2"}), {"/leader/odom": 2}, True)
    assert ann.decode(data, "pentagon") is None  # another swarm's
    for bad in ("not json", "[1, 2]", '{"topology": "triangle"}',
                '{"topology": "triangle", "name": "x", "robots": "f1"}',
                '{"topology": "triangle", "name": "x", "robots": [], "readers": {"/a": "many"}}'):
        assert ann.decode(bad, "triangle") is None, bad
