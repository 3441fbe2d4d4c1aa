"""Issue 6 item 1: lockstep runs are reproducible to the byte."""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

from bringup_scripts.bag import read_raw
from bringup_scripts.testing import run_swarm


def payloads(bag: Path) -> dict[str, list[bytes]]:
    """Every topic's serialized messages, in the order they were recorded."""
    out: dict[str, list[bytes]] = defaultdict(list)
    for m in read_raw(bag):
        out[m.topic].append(m.data)
    return out


def test_two_lockstep_runs_record_identical_payloads(tmp_path: Path, domain_id: int) -> None:
    first = run_swarm("triangle.yaml", tmp_path, 5.0, name="a", domain_id=domain_id)
    second = run_swarm("triangle.yaml", tmp_path, 5.0, name="b", domain_id=domain_id)
    a, b = payloads(first.bag_dir), payloads(second.bag_dir)
    assert set(a) == set(b)
    assert len(a["/leader/odom"]) == 5 * 50 + 1
    for topic in sorted(a):
        assert len(a[topic]) == len(b[topic]), topic
        # within one topic, messages are recorded in stamp order; every byte must agree
        assert a[topic] == b[topic], f"{topic}: payloads differ between two lockstep runs"
    print(f"{sum(len(v) for v in a.values())} messages on {len(a)} topics: identical")


def test_in_process_links_change_no_byte(tmp_path: Path, domain_id: int) -> None:
    """The host's nodes hear each other in-process by default (swarm_ros/local_links.py); with
    every link on DDS instead the bag is the same to the byte."""
    local = run_swarm("triangle.yaml", tmp_path, 5.0, name="local", domain_id=domain_id)
    dds = run_swarm("triangle.yaml", tmp_path, 5.0, name="dds", domain_id=domain_id,
                    extra=("--no-intra-process",))
    a, b = payloads(local.bag_dir), payloads(dds.bag_dir)
    assert set(a) == set(b)
    for topic in sorted(a):
        assert a[topic] == b[topic], f"{topic}: in-process and DDS links recorded different bytes"
