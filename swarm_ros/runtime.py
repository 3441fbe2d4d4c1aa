"""Process plumbing shared by every node's ``main``: DDS setup, spinning, orderly teardown."""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from swarm_ros import dds


def spin(node_factory: Callable[..., Any], args: list[str] | None = None,
         **node_kwargs: Any) -> None:
    """Run one node (``node_factory(**node_kwargs)``) until Ctrl-C or shutdown; tear down
    executor, node, context in order."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    dds.configure()
    rclpy.init(args=args)
    node = None
    executor = SingleThreadedExecutor()
    try:
        node = node_factory(**node_kwargs)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # a callback caught mid-flight by Ctrl-C (its clock or handles already gone) is part of
        # an orderly shutdown, not an error; anything else is
        if rclpy.ok():
            raise
    finally:
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


class Throttle:
    """Says something at most once per ``period_s`` of wall time, counting what it swallowed."""

    def __init__(self, log: Callable[[str], Any], period_s: float = 5.0) -> None:
        self._log, self._period = log, period_s
        self._last = -float("inf")
        self.count = 0

    def __call__(self, message: str) -> None:
        self.count += 1
        now = time.monotonic()
        if now - self._last >= self._period:
            self._last = now
            self._log(f"{message} ({self.count} so far)")
