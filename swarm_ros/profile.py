"""Where a process's time goes, by message kind and node: ``swarm bench lockstep --profile``.

A profiled process (``SWARM_PROFILE=<dir>`` in its environment: the benchmark sets it for one
``swarm run`` and the hosts inherit it) wraps the functions that a tick's work goes through and
adds up, per wrapped function, how often it ran and how long it took *by itself*: time spent in
a wrapped function it called (a node's callback publishing, a publish handing its message to
the tap) is that function's, not the caller's. At exit it writes ``<dir>/<role>_<pid>.json``
with those spans and the process's CPU (all threads) and its main thread's CPU while the clock
ticked (from the first tick: start-up and the report are not a tick's work); what the main
thread spent outside every span is the executor's take and dispatch and the spin loop's Python,
and what other threads spent is DDS's receive threads, the tap readers and the bag's file thread.

Spans are wall time (``perf_counter_ns``, 70 ns a read here; a thread's CPU clock costs 1.2 us
a read, too much to wrap every publish): on a machine with other work, a span that loses the
CPU counts the loss. The nodes' callbacks (about 20 a tick on the triangle) and the
executors' spins, which block while there is nothing to do, are timed on the thread's CPU clock
instead, less the wall time of the timed calls inside them. A wrapper costs about 0.3 us a call, so a profiled run is slower than
a plain one; compare profiles with profiles.

Keys are ``(section, kind, stage)``: ``("message", "odom", "publish")``, ``("node",
"observer", "tick")``. This module only measures; ``bringup_scripts.bench.profile`` installs the
supervisor's side and prints the table.
"""
from __future__ import annotations

import atexit
import json
import os
import resource
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

ENV = "SWARM_PROFILE"  # a directory: profile this process (and its children) into it

Key = tuple[str, str, str]


class Profile:
    """Spans of one process (module docstring)."""

    def __init__(self, role: str) -> None:
        self.role = role
        self.spans: dict[Key, list[int]] = {}  # key -> [calls, ns by itself]
        self._children: list[int] = []  # per open span: ns of the wrapped calls inside it
        self._since: tuple[int, int] | None = None  # (process CPU, main thread CPU) at begin
        self._until: tuple[int, int] | None = None  # ... at the last mark
        self._frozen: dict[Key, list[int]] | None = None

    @staticmethod
    def _cpu() -> tuple[int, int]:
        usage = resource.getrusage(resource.RUSAGE_SELF)
        return int((usage.ru_utime + usage.ru_stime) * 1e9), time.thread_time_ns()

    def begin(self) -> None:
        """Count from now (the first tick): what start-up spent is not a tick's. Call from
        the main thread, as :meth:`mark`."""
        for span in self.spans.values():
            span[0] = span[1] = 0
        self._since = self._until = self._cpu()

    def mark(self, freeze: bool = False) -> None:
        """The CPU counted ends here, so far (each tick; the last tick: the run's end).
        ``freeze``: the spans too (what the drain and teardown do is not counted)."""
        self._until = self._cpu()
        if freeze:
            self._frozen = {k: list(v) for k, v in self.spans.items()}

    def tick(self) -> None:
        """A host's tick: begin at the first, mark at every one."""
        if self._since is None:
            self.begin()
        else:
            self.mark()

    def wrap(self, fn: Callable[..., Any], key: Key, cpu: bool = False) -> Callable[..., Any]:
        """``fn``, timed under ``key`` (its own time: wrapped calls inside it not counted).
        With ``cpu`` its own time is the thread's CPU time (for a call that may block, such as
        an executor's spin: its wait is not work), less the wall time of the calls inside."""
        span = self.spans.setdefault(key, [0, 0])
        children = self._children
        wall = time.perf_counter_ns
        clock = time.thread_time_ns if cpu else wall

        def timed(*args: Any, **kwargs: Any) -> Any:
            children.append(0)
            start = clock()
            started = wall() if cpu else start
            try:
                return fn(*args, **kwargs)
            finally:
                now = wall()
                elapsed = (clock() if cpu else now) - start
                inner = children.pop()
                span[0] += 1
                span[1] += max(elapsed - inner, 0)
                if children:
                    children[-1] += now - started

        return timed

    def patch(self, owner: Any, name: str, key: Key, cpu: bool = False) -> None:
        """Replace ``owner.name`` (a module function, a class's method) by its timed self."""
        setattr(owner, name, self.wrap(getattr(owner, name), key, cpu))

    def dump(self, directory: str | os.PathLike[str]) -> Path:
        """Write the spans and the CPU between :meth:`begin` and the last :meth:`mark`."""
        since, until = self._since or (0, 0), self._until or self._cpu()
        spans = self._frozen if self._frozen is not None else self.spans
        path = Path(directory) / f"{self.role}_{os.getpid()}.json"
        path.write_text(json.dumps({
            "role": self.role, "pid": os.getpid(),
            "cpu_ns": until[0] - since[0], "main_thread_ns": until[1] - since[1],
            "spans": [[*key, calls, ns] for key, (calls, ns) in spans.items() if calls],
        }))
        return path


def start(role: str, at_exit: bool = False) -> Profile | None:
    """A profile of this process if ``SWARM_PROFILE`` says so, else None; the caller dumps it
    into that directory (``at_exit``: when the interpreter exits)."""
    directory = os.environ.get(ENV)
    if not directory:
        return None
    profile = Profile(role)
    if at_exit:
        atexit.register(profile.dump, directory)
    return profile


def kind_of(topic: str) -> str:
    """A topic's message kind: its name without the robot's namespace (``/f1/odom`` -> ``odom``)."""
    parts = topic.strip("/").split("/")
    return "/".join(parts[1:]) if len(parts) > 1 else parts[0]


def codec(profile: Profile) -> None:
    """Time building and parsing the hot path's raw CDR (swarm_ros/cdr.py, convert.py): the
    nodes call them through their modules, so the module attributes are replaced."""
    from swarm_ros import cdr, convert

    for name in ("odometry_cdr", "vector3_cdr", "twist_cdr", "tf_cdr"):
        profile.patch(convert, name, ("message", name.removesuffix("_cdr"), "build"))
    for name in ("encode_leader_estimate", "encode_no_estimate"):
        profile.patch(cdr, name, ("message", "leader_estimate", "build"))
    for name in ("decode_odometry", "decode_twist", "decode_twist_stamped", "decode_estimate",
                 "decode_vector3_stamped"):
        profile.patch(cdr, name, ("message", name.removeprefix("decode_"), "deserialize"))


def publishers(profile: Profile, nodes: Iterable[Any], stage: str) -> None:
    """Time every publisher's ``publish`` as it is now, under ``stage``: first the DDS write
    (``publish``), then again once the in-process links and the tap wrap it (``links + tap``:
    their own share)."""
    for node in nodes:
        for pub in node.publishers:
            pub.publish = profile.wrap(pub.publish, ("message", kind_of(pub.topic_name), stage))


def callbacks(profile: Profile, nodes: Iterable[Any], hub: Any, links: Any) -> None:
    """Time every node's callbacks: its tick handler (through the clock hub), what its
    in-process links deliver, its DDS subscriptions' callbacks."""
    if hub is not None:
        hub._handlers[:] = [profile.wrap(h, ("node", _name(_owner(h)), "tick"), cpu=True)
                            for h in hub._handlers]
    for node in nodes:
        for sub in node.subscriptions:
            sub.callback = profile.wrap(sub.callback, ("node", _name(node), "dds input"),
                                        cpu=True)
    for readers in getattr(links, "_readers", {}).values():
        for reader in readers:
            reader.callback = profile.wrap(reader.callback,
                                           ("node", _name(_owner(reader.callback)),
                                            "in-process input"), cpu=True)


def _owner(callback: Any) -> Any:
    """The node of a bound method or of a ``functools.partial`` of one."""
    return getattr(callback, "__self__", None) or getattr(getattr(callback, "func", None),
                                                          "__self__", None)


def _name(node: Any) -> str:
    try:
        name = str(node.get_name())
    except AttributeError:  # not a node
        return type(node).__name__
    return "clock_hub" if name.startswith("clock_hub") else name
