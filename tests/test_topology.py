"""Topology files: the shipped ones load; each malformed one gets one line naming field and value."""
from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

from bringup_scripts.bringup import topology_file
from formation_core.topology import Role, TopologyError

LEADER_ONLY = """
robots:
  - name: leader
    role: leader
    initial_pose: {x: 0.2, y: 0.15, theta_deg: 30}
    reference:
      profile: {type: cosine, v_amp: 3.25, v_freq: 0.55, w_amp: 1.5, w_freq: 0.5}
"""

SWARM = """
robots:
  - {name: leader, role: leader, initial_pose: [0.1, 0.3, 0.0]}
  - {name: f1, role: follower, initial_pose: [-0.2, 0.5, 0.0], offset: [-0.4, 0.1]}
  - {name: f2, role: follower, initial_pose: [-0.1, -0.3, 0.0], offset: [-0.8, -0.3]}
  - {name: f3, role: follower, initial_pose: [0.1, -0.1, 0.0], offset: [-0.4, -0.5]}
edges: [leader -> f1, f1 -> f2, f2 -> f3, f3 -> f1]
"""


def write(tmp_path: Path, text: str, name: str = "t.yaml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_shipped_leader_topology_is_paper_part_1() -> None:
    topo = topology_file.load("leader.yaml")
    leader = topo.leader
    assert leader.name == "leader" and leader.role is Role.LEADER
    assert leader.slip == (1.5, 1.5)
    assert leader.initial_pose == pytest.approx((0.2, 0.15, np.pi / 6))
    assert leader.reference is not None
    assert leader.reference.profile.v_amp == 3.25
    assert leader.controller_overrides["mode"] == "adaptive"
    assert topo.duration_s == 60 and topo.rate_hz == 50


def test_every_shipped_topology_loads() -> None:
    names = topology_file.shipped_names()
    assert "leader.yaml" in names
    for name in names:
        topology_file.load(name)


def test_directed_graph_and_pinning(tmp_path: Path) -> None:
    topo = topology_file.load(write(tmp_path, SWARM))
    assert topo.in_neighbours("f1") == ("f3",)
    assert topo.pinned("f1") and not topo.pinned("f2")
    assert not topo.is_undirected()
    np.testing.assert_allclose(topo.pinning_matrix(), [[2, 0, -1], [-1, 1, 0], [0, -1, 1]])


def test_undirected_shorthand_gives_symmetric_positive_definite_h(tmp_path: Path) -> None:
    topo = topology_file.load(write(tmp_path, SWARM.replace(
        "edges: [leader -> f1, f1 -> f2, f2 -> f3, f3 -> f1]", "edges: [leader -> f1, f1 -- f2, f2 -- f3]")))
    h = topo.pinning_matrix()
    assert topo.is_undirected()
    np.testing.assert_allclose(h, h.T)
    assert np.linalg.eigvalsh(h).min() > 0


BAD = [
    # (mutation of SWARM or a whole file, expected field, expected fragment of the message)
    ("robots: 3", "robots", "non-empty list"),
    (SWARM.replace("role: leader", "role: boss"), "robots[0].role", "'boss'"),
    (SWARM.replace("offset: [-0.4, 0.1]", "offset: [-0.4]"), "robots[1].offset", "[dx, dy]"),
    (SWARM.replace(", offset: [-0.4, 0.1]", ""), "robots[1].offset", "missing required field"),
    (SWARM.replace("name: f2", "name: f1"), "robots[2].name", "duplicate robot name"),
    (SWARM.replace("role: follower, initial_pose: [-0.2", "role: leader, initial_pose: [-0.2")
     .replace(", offset: [-0.4, 0.1]", ""), "robots", "exactly one robot with role: leader"),
    (SWARM.replace("role: leader,", "role: follower, offset: [0, 0],"), "robots",
     "exactly one robot with role: leader"),
    (SWARM.replace("f3 -> f1]", "f3 -> f9]"), "edges[3]", "unknown robot 'f9'"),
    (SWARM.replace("f3 -> f1]", "f3 -> f3]"), "edges[3]", "self-loop"),
    (SWARM.replace("edges: [leader -> f1, ", "edges: ["), "edges", "no directed path from the leader"),
    (SWARM.replace("initial_pose: [0.1, 0.3, 0.0]", "initial_pose: [0.1, .nan, 0.0]"),
     "robots[0].initial_pose", "finite"),
    (SWARM.replace("initial_pose: [0.1, 0.3, 0.0]", "initial_pose: [0.1, 'a', 0.0]"),
     "robots[0].initial_pose", "number"),
    (SWARM + "colour: red\n", "colour", "unknown key"),
    (SWARM.replace("role: leader,", "role: leader, slip: {left: -1},"), "robots[0].slip.left", "> 0"),
    (SWARM.replace("role: leader,", "role: leader, controller: {k99: 1},"),
     "robots[0].controller.k99", "unknown parameter"),
    (SWARM.replace("role: leader,", "role: leader, controller: {k10: fast},"),
     "robots[0].controller.k10", "'fast'"),
    (SWARM.replace("role: leader,", "role: leader, wheel: {radius_m: 0},"),
     "robots[0].wheel.radius_m", "> 0"),
    (SWARM.replace("name: f2", "name: 2f"), "robots[2].name", "must start with a letter"),
    (SWARM.replace("f3 -> f1]", "f1 -> leader]"), "edges[3]", "leader hears no one"),
    (SWARM.replace("f3 -> f1]", "f3 => f1]"), "edges[3]", "must read"),
    (LEADER_ONLY.replace("type: cosine", "type: spiral"), "robots[0].reference.profile.type",
     "'spiral'"),
    ("robots:\n  - name: x\n   role: leader\n", "line", "not valid YAML"),
]


@pytest.mark.parametrize("text,field,fragment", BAD)
def test_malformed_topology_gets_one_line_naming_field_and_value(
    tmp_path: Path, text: str, field: str, fragment: str
) -> None:
    path = write(tmp_path, text, "bad.yaml")
    with pytest.raises(TopologyError) as info:
        topology_file.load(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: {field}")
    assert fragment in message


def test_missing_file_names_the_shipped_ones() -> None:
    with pytest.raises(TopologyError, match="no such topology file.*leader.yaml"):
        topology_file.load("nope.yaml")
