"""One typed path from topology to node: what the plan gives a node is a ROS parameter of its
own type (bool, double, string, double array, string array), never JSON or a joined list."""
from __future__ import annotations

import json

import pytest

from bringup_scripts.bringup import plan, topology_file
from formation_core.kinematics import ConstantSlip
from formation_core.slip import VaryingSlip, slip_field
from formation_core.topology import LinkFault
from swarm_ros import links


def _looks_encoded(value: str) -> bool:
    try:
        return isinstance(json.loads(value), (list, dict))
    except ValueError:
        return "," in value


@pytest.mark.parametrize("name", topology_file.shipped_names())
def test_every_node_parameter_is_typed(name: str) -> None:
    topology = topology_file.load(name)
    for node in plan.plan_nodes(topology):
        for key, value in node.parameters:
            if isinstance(value, list):
                assert value and len({type(v) for v in value}) == 1, (node.label, key, value)
                assert type(value[0]) in (float, str), (node.label, key, value)
            else:
                assert type(value) in (bool, float, int, str), (node.label, key, value)
                assert not (isinstance(value, str) and _looks_encoded(value)), (node.label, key)


def test_the_plan_passes_slip_patches_ramps_and_neighbours_as_arrays() -> None:
    nodes = {n.label: dict(n.parameters) for n in plan.plan_nodes(topology_file.load("patches.yaml"))}
    patches = nodes["/f1/sim_robot"]["slip_patches"]
    assert len(patches) == 12 and patches[:6] == [4.0, 8.0, -50.0, 50.0, 1.2, 1.9]
    assert nodes["/f1/observer_node"]["neighbours"] == ["f3"]
    assert nodes["/f1/sim_robot"]["rate_hz"] == 50.0
    field = slip_field(1.5, 1.5, [], patches)
    assert isinstance(field, VaryingSlip) and field.ratios(0.0, 5.0, 0.0) == (1.2, 1.9)
    assert isinstance(slip_field(1.5, 1.5), ConstantSlip)
    with pytest.raises(ValueError, match="6 values per patch"):
        slip_field(1.5, 1.5, [], patches[:5])


def test_link_faults_go_as_arrays_and_come_back() -> None:
    faults = {"f3": LinkFault(0.2, 0.05, ((1.0, 0.5), (4.0, 1.0)), 7), "leader": LinkFault(0.0, 0.1)}
    p = links.parameters(faults)
    assert p["link_sources"] == ["f3", "leader"]
    assert p["link_outages"] == [0.0, 1.0, 0.5, 0.0, 4.0, 1.0]
    channels = links.channels(p, "f1")
    assert set(channels) == {"f3", "leader"}
    assert channels["f3"].outages == ((1.0, 0.5), (4.0, 1.0)) and channels["leader"].outages == ()
    assert channels["f3"].drop == 0.2 and channels["leader"].delay_s == 0.1
    assert links.channels(links.parameters({}), "f1") == {}
    with pytest.raises(ValueError):
        links.channels({**p, "link_drop": [0.1]}, "f1")
