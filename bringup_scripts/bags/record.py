"""``swarm record``: record a running ROS graph (any robots, drivers, replays) until Ctrl-C.

The same recorder as ``swarm run`` uses, in its own process: serialized messages of every topic
(or of ``--topics``), picked up as they appear, into a rosbag2-layout MCAP bag. On SIGINT or
SIGTERM it keeps spinning until nothing new has arrived for a moment (every message already
delivered to it is written), then closes the bag with its index and summary. After a SIGKILL the
bag is recoverable (``swarm recover``) up to the last flush, at most ``flush_period_s`` old.
"""
from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path

from bringup_scripts.bags.writer import FLUSH_PERIOD_S, BagWriter
from swarm_ros import convert, dds, topics

DRAIN_QUIET_S = 0.3
DRAIN_MAX_S = 5.0


def record(bag_dir: Path, only: list[str] | None, domain_id: int | None, sim_time: bool,
           quiet: bool = False, flush_period_s: float = FLUSH_PERIOD_S) -> tuple[int, Path]:
    dds.configure(domain_id)
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor

    from bringup_scripts.bags.recorder import Recorder, drain

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    sim_now = {"ns": 0}

    def on_message(topic: str, data: bytes) -> None:
        stamp = convert.raw_stamp_ns(data) if topic == topics.CLOCK else None
        if stamp is not None:
            sim_now["ns"] = stamp

    clock = (lambda: sim_now["ns"]) if sim_time else time.time_ns
    writer = BagWriter(bag_dir, flush_period_s=flush_period_s)
    context = Context()
    rclpy.init(context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    executor = EventsExecutor(context=context)
    recorder = None
    try:
        recorder = Recorder(writer, {}, log_time_ns=clock, on_message=on_message,
                            discovery_period_s=0.2, flush_period_s=flush_period_s,
                            only=set(only) if only else None, context=context)
        executor.add_node(recorder)
        if not quiet:
            print(f"swarm: recording to {bag_dir} (Ctrl-C to stop)", file=sys.stderr, flush=True)
        print("RECORDING", flush=True)  # for scripts and tests: the recorder is up
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
        drain(executor, recorder, DRAIN_QUIET_S, DRAIN_MAX_S)
        return recorder.received, bag_dir
    finally:
        executor.shutdown()
        if recorder is not None:
            recorder.destroy_node()
        writer.close()
        rclpy.try_shutdown(context=context)
