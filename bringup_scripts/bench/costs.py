"""What the pieces of a robot-tick cost, for ``swarm bench scale --costs`` and ``--codec``, and a
host process under cProfile (``python -m bringup_scripts.bench.scale --profile-host``)."""
from __future__ import annotations

import sys
import time
from typing import Any

PROFILE_FLAG = "--profile-host"


def profile_host(out_path: str, host_argv: list[str]) -> int:
    """``python -m bringup_scripts.bringup.host HOST_ARGS`` under cProfile with the main thread's CPU
    time as the clock (wall time would count the executor's waits), written to ``out_path`` when
    the host exits (SIGINT). Start it beside a ``swarm run --robots ...`` that hosts the rest."""
    import cProfile
    import runpy

    profiler = cProfile.Profile(time.thread_time)
    sys.argv = ["bringup_scripts.bringup.host", *host_argv]
    profiler.enable()
    try:
        runpy.run_module("bringup_scripts.bringup.host", run_name="__main__")
    except SystemExit:
        pass
    finally:
        profiler.disable()
        profiler.dump_stats(out_path)
    return 0


def operation_costs(repeats: int = 3000) -> list[tuple[str, float]]:
    """CPU time [us] (this thread, no profiler) of the pieces a robot-tick is made of."""
    import numpy as np
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.serialization import deserialize_message, serialize_message

    from formation_core.kinematics import ConstantSlip, PlantState, WheelGeometry, integrate_plant
    from swarm_ros import convert, qos

    context = Context()
    rclpy.init(context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node("bench_scale_costs", context=context)
    try:
        pose = np.array([1.0, 2.0, 0.3])
        odom = convert.odometry(10**9, pose, 0.5, 0.1, "world", "f1/base_link")
        raw = serialize_message(odom)
        publisher = node.create_publisher(Odometry, "/bench_scale_costs/odom", qos.STATE)
        geometry = WheelGeometry(0.05, 0.10, 200.0)
        plant = PlantState(pose=pose, time_s=0.0)
        slip, wheels = ConstantSlip(1.5, 1.5), np.array([10.0, 11.0])
        cases = [
            ("build an Odometry (convert.odometry)",
             lambda: convert.odometry(10**9, pose, 0.5, 0.1, "world", "f1/base_link")),
            ("serialize an Odometry", lambda: serialize_message(odom)),
            ("publish an Odometry (no subscriber)", lambda: publisher.publish(odom)),
            ("deserialize an Odometry", lambda: deserialize_message(raw, Odometry)),
            ("build a Vector3Stamped (convert.vector3)",
             lambda: convert.vector3(10**9, (1.0, 2.0, 3.0))),
            ("integrate one plant step (integrate_plant, 20 ms)",
             lambda: integrate_plant(plant, wheels, slip, geometry, 0.02, 0.005)),
        ]
        out = []
        for label, call in cases:
            call()
            start = time.thread_time()
            for _ in range(repeats):
                call()
            out.append((label, (time.thread_time() - start) / repeats * 1e6))
        return out
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def codec_costs(repeat: int = 20000) -> dict[str, tuple[float, float]]:
    """Per-call time [us] of each codec function and of the rclpy path it replaces (message
    built by :mod:`swarm_ros.convert` and serialised; deserialised and read by convert):
    {name: (codec, rclpy)}. Printed by ``--codec``."""
    import timeit

    from rclpy.serialization import deserialize_message, serialize_message
    from rosgraph_msgs.msg import Clock

    from formation_core.observer import LeaderEstimate
    from swarm_ros import cdr, convert

    est = LeaderEstimate(12.5, (1.0, 2.0, 0.3), (0.1, 0.2, 0.01), 0.5, 0.0, 0.1, 0.0)
    types = convert.Odometry, convert.Vector3Stamped, convert.Twist, convert.TwistStamped
    odom, vec, tw = (serialize_message(m) for m in (
        convert.odometry(123_456_789_012, (1.0, 2.0, 0.3), 0.5, 0.1, "odom", "robot_1/base"),
        convert.vector3(123_456_789_012, [1.0, 2.0, 3.0], "robot_1"), convert.twist(0.5, 0.1, False)))
    tws = serialize_message(convert.twist(0.5, 0.1, True, 123_456_789_012, "robot_1"))
    js, clk = serialize_message(convert.leader_estimate_msg(est, "world")), cdr.encode_clock(12_345)
    cases: dict[str, tuple[Any, Any]] = {
        "encode_odometry": (
            lambda: cdr.encode_odometry(123_456_789_012, 1.0, 2.0, 0.3, 0.5, 0.1, "odom",
                                        "robot_1/base"),
            lambda: serialize_message(convert.odometry(123_456_789_012, (1.0, 2.0, 0.3), 0.5, 0.1,
                                                       "odom", "robot_1/base"))),
        "encode_vector3_stamped": (
            lambda: cdr.encode_vector3_stamped(123_456_789_012, 1.0, 2.0, 3.0, "robot_1"),
            lambda: serialize_message(convert.vector3(123_456_789_012, [1.0, 2.0, 3.0], "robot_1"))),
        "encode_twist": (lambda: cdr.encode_twist(0.5, 0.1),
                         lambda: serialize_message(convert.twist(0.5, 0.1, False))),
        "encode_twist_stamped": (
            lambda: cdr.encode_twist_stamped(123_456_789_012, 0.5, 0.1, "robot_1"),
            lambda: serialize_message(convert.twist(0.5, 0.1, True, 123_456_789_012, "robot_1"))),
        "encode_leader_estimate": (
            lambda: cdr.encode_leader_estimate(est, "world"),
            lambda: serialize_message(convert.leader_estimate_msg(est, "world"))),
        "encode_no_estimate": (lambda: cdr.encode_no_estimate(123_456_789_012, "world"),
                               lambda: serialize_message(convert.no_estimate_msg(123_456_789_012,
                                                                                 "world"))),
        "encode_clock": (lambda: cdr.encode_clock(123_456_789_012),
                         lambda: serialize_message(Clock(clock=convert.to_stamp(123_456_789_012)))),
        "decode_odometry": (lambda: cdr.decode_odometry(odom),
                            lambda: convert.odometry_state(deserialize_message(odom, types[0]))),
        "decode_vector3_stamped": (lambda: cdr.decode_vector3_stamped(vec),
                                   lambda: deserialize_message(vec, types[1])),
        "decode_twist": (lambda: cdr.decode_twist(tw),
                         lambda: convert.twist_values(deserialize_message(tw, types[2]))),
        "decode_twist_stamped": (lambda: cdr.decode_twist_stamped(tws),
                                 lambda: convert.twist_values(deserialize_message(tws, types[3]))),
        "decode_leader_estimate": (
            lambda: cdr.decode_leader_estimate(js),
            lambda: convert.leader_estimate(deserialize_message(js, convert.LeaderEstimateMsg))),
        "decode_clock": (lambda: cdr.decode_clock(clk), lambda: deserialize_message(clk, Clock)),
    }

    def per_call(f: Any) -> float:
        return min(timeit.repeat(f, number=repeat // 5, repeat=5)) / (repeat // 5) * 1e6

    return {name: (per_call(ours), per_call(theirs)) for name, (ours, theirs) in cases.items()}

