"""``swarm formation``: change the formation of a running swarm through the followers' parameters.

Each follower's ``offset_x_m``, ``offset_y_m`` (and optionally ``offset_frame``) are set through its
``set_parameters`` service in one call per follower; the followers re-converge without a restart.
"""
from __future__ import annotations

import time
from typing import Any

from formation_core.topology import Topology
from swarm_ros import dds, params

SERVICE_TIMEOUT_S = 10.0
BUILTIN_SPACING_M = 0.4


class FormationError(RuntimeError):
    """The formation could not be applied; one line."""


def shape_offsets(topology: Topology, shape: str) -> dict[str, tuple[float, float]]:
    """Offsets of ``shape``: the topology's own shapes, ``initial``, or the built-in ``line``
    (followers in file order, 0.4 m apart, straight behind the leader)."""
    try:
        return topology.formation(shape)
    except KeyError:
        pass
    if shape == "line":
        return {r.name: (-BUILTIN_SPACING_M * (k + 1), 0.0) for k, r in enumerate(topology.followers)}
    known = ["initial", "line"] + [n for n, _ in topology.formations]
    raise FormationError(f"unknown formation {shape!r} (known: {', '.join(sorted(set(known)))})")


class Switch:
    """One formation change on ``node``: the followers' set_parameters_atomically clients, made
    now (so that they match while the swarm runs), then :meth:`send` all at once and
    :meth:`results` once every answer is in. Spinning is the caller's (its executor has ``node``)."""

    def __init__(self, node: Any, offsets: dict[str, tuple[float, float]],
                 frame: str | None = None) -> None:
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParametersAtomically

        self._calls: dict[str, tuple[Any, Any]] = {}
        self._futures: dict[str, Any] = {}
        for name, (dx, dy) in offsets.items():
            client = node.create_client(SetParametersAtomically,
                                        f"/{name}/{params.FOLLOWER}/set_parameters_atomically")
            request = SetParametersAtomically.Request()
            request.parameters = [
                Parameter(name=k, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                       double_value=float(v)))
                for k, v in (("offset_x_m", dx), ("offset_y_m", dy))]
            if frame is not None:
                request.parameters.append(Parameter(name="offset_frame", value=ParameterValue(
                    type=ParameterType.PARAMETER_STRING, string_value=frame)))
            self._calls[name] = (client, request)

    def missing(self) -> list[str]:
        """The followers whose service is not (yet) there."""
        return [name for name, (client, _) in self._calls.items() if not client.service_is_ready()]

    def send(self) -> None:
        """Every request at once, so that the followers switch within a tick or two."""
        self._futures = {name: client.call_async(request)
                         for name, (client, request) in self._calls.items()}

    @property
    def sent(self) -> bool:
        return bool(self._futures)

    def answered(self) -> bool:
        return self.sent and all(f.done() for f in self._futures.values())

    def results(self) -> dict[str, str]:
        """follower -> 'ok' or the follower's reason for refusing."""
        out = {}
        for name, future in self._futures.items():
            result = future.result().result
            out[name] = "ok" if result.successful else (result.reason or "refused")
        return out


def apply(topology: Topology, offsets: dict[str, tuple[float, float]], frame: str | None = None,
          domain_id: int | None = None) -> dict[str, str]:
    """Set the offsets on the running followers; returns follower -> 'ok' or the refusal."""
    dds.configure(domain_id)
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    context = Context()
    rclpy.init(context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node("swarm_formation", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        switch = Switch(node, offsets, frame)
        deadline = time.monotonic() + SERVICE_TIMEOUT_S
        while missing := switch.missing():  # every follower found first ...
            if time.monotonic() > deadline:
                raise FormationError(f"follower {missing[0]} is not running (no /{missing[0]}/"
                                     f"{params.FOLLOWER}/set_parameters_atomically service)")
            executor.spin_once(timeout_sec=0.05)
        switch.send()  # ... then all requests at once
        while not switch.answered():
            if time.monotonic() > deadline:
                raise FormationError("followers did not answer within "
                                     f"{SERVICE_TIMEOUT_S:.0f} s")
            executor.spin_once(timeout_sec=0.05)
        return switch.results()
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
