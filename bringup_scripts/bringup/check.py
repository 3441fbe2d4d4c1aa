"""``swarm check``: validate a topology without running it and show who hears whom."""
from __future__ import annotations

from typing import Any

import numpy as np

from formation_core.topology import Driver, Topology, hop_depths
from swarm_ros import params

# Where the laws were measured (docs/laws.md, "Any rate"): every shipped scenario at 20-100 Hz
# with the shipped gains. A gain times the control period is what the sampled loop feels; the
# largest measured is the shipped gain at 20 Hz.
MEASURED_RATES_HZ = (20.0, 100.0)
_SAMPLED_GAINS = {"leader": ("k10", "k20"), "follower": ("k1",)}


def _sampled_products(kind: str, values: dict) -> dict[str, float]:
    out = {name: float(values[name]) for name in _SAMPLED_GAINS[kind]}
    if kind == "follower":
        out["k2*k3"] = float(values["k2"]) * float(values["k3"])
    return out


def outside_measured_region(topology: Topology) -> str | None:
    """One line when the topology's rate or a robot's gains (per control period) lie outside the
    region the laws were measured in; None inside it."""
    low, high = MEASURED_RATES_HZ
    rate = topology.rate_hz
    if not low <= rate <= high:
        return (f"rate_hz {rate:g} is outside the measured {low:g}-{high:g} Hz (docs/laws.md): "
                "check the run's errors before trusting it")
    for robot in topology.robots:
        kind = robot.role.value
        node = params.LEADER_CONTROLLER if kind == "leader" else params.FOLLOWER
        shipped = _sampled_products(kind, params.node_defaults(node))
        used = _sampled_products(kind, {**params.node_defaults(node), **robot.controller_overrides})
        for name, value in used.items():
            if value / rate > shipped[name] / low + 1e-12:
                return (f"{robot.name}: {name} = {value:g} at {rate:g} Hz is {value / rate:.3g} per "
                        f"period, beyond the measured {shipped[name] / low:.3g} (docs/laws.md): "
                        "check the run's errors before trusting it")
    return None


def hops_from_leader(topology: Topology) -> dict[str, int]:
    """Length of the shortest directed path from the leader to every robot."""
    return hop_depths(topology.edges, topology.leader.name)


def _driver(robot: object) -> str:
    """What ``swarm check`` says of a robot on an external driver (nothing for a simulated one)."""
    r: Any = robot
    if r.driver is not Driver.EXTERNAL:
        return ""
    return f"  driver: external (odometry {r.topic('odom')}, commands {r.topic('cmd_vel')})"


def describe(topology: Topology, source: str) -> str:
    followers = topology.followers
    kind = "undirected" if topology.is_undirected() else "directed"
    lines = [f"{source}: ok - {topology.name}: 1 leader, {len(followers)} followers, "
             f"{len(topology.edges)} directed edges ({kind} among followers), "
             f"{topology.duration_s:g} s at {topology.rate_hz:g} Hz"]
    leader = topology.leader
    ref = leader.reference
    lines.append(f"  {leader.name} (leader): "
                 + (f"slip {leader.slip[0]:g}/{leader.slip[1]:g}" if not _driver(leader)
                    else "slip: the robot's own")
                 + (f", tracks a {ref.profile.kind.value} reference" if ref else ", no reference")
                 + _driver(leader))
    hops = hops_from_leader(topology)
    width = max(len(r.name) for r in topology.robots)
    for r in followers:
        heard = list(topology.in_neighbours(r.name))
        if topology.pinned(r.name):
            heard.insert(0, f"{leader.name} (pinned)")
        assert r.offset is not None
        lines.append(f"  {r.name:<{width}} hears {', '.join(heard):<28} offset "
                     f"({r.offset[0]:+.2f}, {r.offset[1]:+.2f}) m  {hops[r.name]} hop(s)  "
                     + (f"slip {r.slip[0]:g}/{r.slip[1]:g}" if not _driver(r) else
                        f"slip: the robot's own{_driver(r)}"))
    external = [r.name for r in topology.robots if r.driver is Driver.EXTERNAL]
    lines.append("  external drivers: " + (", ".join(external) + " (start them before `swarm "
                                            "run`: docs/drivers.md)" if external
                                            else "none (every robot on sim_robot)"))
    if topology.formations:
        lines.append("  formations: " + ", ".join(["initial"] + [n for n, _ in topology.formations]))
    outside = outside_measured_region(topology)
    if outside is not None:
        lines.append(f"  warning: {outside}")
    if not followers:  # a leader alone: no follower graph, no H
        return "\n".join(lines)
    eig = spectrum(topology)
    if eig is None:
        lines.append(f"  eigenvalues of H not computed for {len(followers)} followers (over "
                     f"{MAX_SPECTRUM_FOLLOWERS}: a dense eigensolve takes seconds); every follower "
                     "has a directed path from the leader, so every eigenvalue has a positive real "
                     "part")
    elif topology.is_undirected():
        lines.append("  eigenvalues of H = L + diag(a_i0): " + _listed(eig)
                     + ("  (positive definite)" if eig.min() > 0 else "  (NOT positive definite)"))
    else:
        lines.append("  H is not symmetric (directed graph); real parts of its eigenvalues: "
                     + _listed(eig))
    return "\n".join(lines)


MAX_SPECTRUM_FOLLOWERS = 400  # a dense eigensolve of 400 x 400: about 0.1 s; of 5000: 30 s
LISTED = 12  # more eigenvalues than this: the smallest and largest few


def spectrum(topology: Topology) -> np.ndarray | None:
    """The real parts of the eigenvalues of H = L + diag(a_i0), ascending; None for a swarm
    too large to solve densely within a second (:data:`MAX_SPECTRUM_FOLLOWERS`). The parser has
    checked that the leader reaches every follower, which alone makes every real part positive
    (H is then a nonsingular M-matrix)."""
    if len(topology.followers) > MAX_SPECTRUM_FOLLOWERS:
        return None
    h = topology.pinning_matrix()
    if topology.is_undirected():
        return np.sort(np.linalg.eigvalsh(h))
    return np.sort(np.linalg.eigvals(h).real)


def _listed(eig: np.ndarray) -> str:
    if len(eig) <= LISTED:
        return ", ".join(f"{e:.4f}" for e in eig)
    half = LISTED // 2
    return (", ".join(f"{e:.4f}" for e in eig[:half]) + f", ... ({len(eig) - LISTED} more), "
            + ", ".join(f"{e:.4f}" for e in eig[-half:]))
