"""Issue 6 item 1: lockstep runs are reproducible to the byte."""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import pytest

from bringup_scripts.bags.reader import read_raw
from bringup_scripts.testing import SwarmBag, next_domain, run_swarm

# the three comparisons share one reference run: on one pytest-xdist worker (make test's
# --dist loadgroup), so that it is made once
pytestmark = [pytest.mark.graph, pytest.mark.xdist_group("lockstep_reference")]


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> SwarmBag:
    """5 s of the triangle in lockstep, with every default (in-process links, host taps)."""
    return run_swarm("triangle.yaml", tmp_path_factory.mktemp("reference"), 5.0, name="a",
                     domain_id=next_domain())


def payloads(bag: Path) -> dict[str, list[bytes]]:
    """Every topic's serialized messages, in the order they were recorded."""
    out: dict[str, list[bytes]] = defaultdict(list)
    for m in read_raw(bag):
        out[m.topic].append(m.data)
    return out


def same_bytes(reference: SwarmBag, tmp_path: Path, domain_id: int, name: str,
               extra: tuple[str, ...], differ: str) -> dict[str, list[bytes]]:
    """A 5 s run of the triangle with ``extra`` options against the reference run: the same
    topics, and on each the same messages to the byte (within one topic, messages are recorded
    in stamp order); the reference's payloads. ``differ`` says what differs when they do not."""
    other = run_swarm("triangle.yaml", tmp_path, 5.0, name=name, domain_id=domain_id, extra=extra)
    a, b = payloads(reference.bag_dir), payloads(other.bag_dir)
    assert set(a) == set(b)
    for topic in sorted(a):
        assert len(a[topic]) == len(b[topic]), topic
        assert a[topic] == b[topic], f"{topic}: {differ}"
    return a


def test_two_lockstep_runs_record_identical_payloads(reference: SwarmBag, tmp_path: Path,
                                                    domain_id: int) -> None:
    a = same_bytes(reference, tmp_path, domain_id, "b", (),
                   "payloads differ between two lockstep runs")
    assert len(a["/leader/odom"]) == 5 * 50 + 1
    print(f"{sum(len(v) for v in a.values())} messages on {len(a)} topics: identical")


def test_in_process_links_change_no_byte(reference: SwarmBag, tmp_path: Path,
                                        domain_id: int) -> None:
    """The host's nodes hear each other in-process by default (swarm_ros/local_links.py); with
    every link on DDS instead the bag is the same to the byte."""
    same_bytes(reference, tmp_path, domain_id, "dds", ("--no-intra-process",),
               "in-process and DDS links recorded different bytes")


def test_the_reader_gate_changes_no_byte(reference: SwarmBag, tmp_path: Path,
                                         domain_id: int) -> None:
    """By default a host writes to DDS only the topics a DDS reader reads (29 of the triangle's
    36 have none: swarm_ros/reader_gate.py); with every write to DDS (``--publish-unread``,
    as before the gate) the bag is the same to the byte."""
    same_bytes(reference, tmp_path, domain_id, "unread", ("--publish-unread",),
               "the gate changed what was recorded")


def test_recording_through_host_taps_changes_no_byte(reference: SwarmBag, tmp_path: Path,
                                                    domain_id: int) -> None:
    """The hosts hand their messages to the recorder through pipes by default (swarm_ros/tap.py);
    recorded over DDS instead, the bag holds the same bytes. Through the taps, every message of
    a lockstep tick is logged at that tick (one log time for what one turn of a host published,
    read before the tick's last answer releases the next one)."""
    from swarm_ros.convert import raw_stamp_ns

    a = same_bytes(reference, tmp_path, domain_id, "dds", ("--record-over-dds",),
                   "tapped and DDS recording differ")
    assert len(a["/f3/formation_offset"]) > 200
    late = [(m.topic, m.log_time_ns, raw_stamp_ns(m.data)) for m in read_raw(reference.bag_dir)
            if m.topic != "/clock" and m.topic.endswith(("odom", "slip_estimate", "formation_error",
                                                        "formation_offset", "tracking_error"))
            and raw_stamp_ns(m.data) != m.log_time_ns]
    assert not late, f"{len(late)} messages logged at another tick than their stamp: {late[:3]}"


def test_the_reference_bag_has_tf_and_a_leader_estimate_at_every_tick(reference: SwarmBag) -> None:
    """/tf holds both transforms of every robot at every tick, and every follower's
    leader_estimate is a swarm_interfaces/LeaderEstimate at every tick (tests/test_tf.py)."""
    from test_tf import assert_tf_and_estimates

    assert_tf_and_estimates(reference.bag_dir)
