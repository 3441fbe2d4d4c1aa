"""A host's publications handed to its supervisor's recorder through a pipe, not through DDS.

rosbag2 lets a recorder run as a component in the process of the nodes it records, so that
recording costs no middleware delivery; a ``swarm run`` host is a Python process apart from the
recorder, so it does the next best thing. Every message a host's nodes publish still goes to
DDS while a DDS reader reads it (the other robots, the user's tools, another bringup's recorder:
:mod:`swarm_ros.reader_gate`), but the supervisor's
recorder no longer subscribes to those topics: the host also appends each message to a
:class:`Tap`, which writes what a turn of the host's executor published to a pipe in one
``write``, and the supervisor's :class:`TapReader` hands them to the recorder in publication
order. A DDS writer with no reader in another process then costs the host less (no shared-memory
delivery and no wake-up of the recorder's receive thread per message), and the recorder no
longer takes each message from a DDS reader. Measured on 64 robots in real time (BENCHMARKS.md):
the recorder's subscriptions were about half of the CPU of the run.

A host that dies in the middle of a turn takes with it what that turn published so far (over
DDS those messages would have reached the recorder); ``swarm run`` therefore records over DDS
in runs that kill hosts on purpose (``--kill``, ``--respawn``).

Stream: frames of ``<index u16><length u32><payload>``; index ``TOPIC`` announces a topic (payload
JSON ``[index, topic, type]``) before its first message. One writer per pipe, so frames never
interleave; a reader may get a frame in pieces.
"""
from __future__ import annotations

import contextlib
import json
import os
import struct
import threading
from collections.abc import Callable, Iterable
from typing import Any

NOT_TAPPED = frozenset({"/parameter_events", "/rosout"})
TOPIC = 0xFFFF  # frame index of a topic announcement
_HEADER = struct.Struct("<HI")
PIPE_BYTES = 1 << 20  # pipe capacity asked for: about 3 ticks of 64 robots' messages
_F_SETPIPE_SZ = 1031  # fcntl command (Linux)


def widen(fd: int) -> None:
    """Ask for a pipe of PIPE_BYTES (Linux; elsewhere, or if refused, the default stays)."""
    try:
        import fcntl

        fcntl.fcntl(fd, _F_SETPIPE_SZ, PIPE_BYTES)
    except (ImportError, OSError):
        pass


def _type_name(msg_type: Any) -> str:
    module = msg_type.__module__.split(".")  # e.g. nav_msgs.msg._odometry
    return f"{module[0]}/{module[1]}/{msg_type.__name__}"


class Tap:
    """The host side: every publication of the connected nodes, framed, written on
    :meth:`flush`. After the supervisor is gone (a broken pipe) it stops writing."""

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._frames: list[bytes] = []
        self.topics: dict[str, str] = {}  # topic -> type, in announcement order
        self.broken = False

    def connect(self, nodes: Iterable[Any]) -> dict[str, str]:
        """Tap every publisher of ``nodes`` (call after any other publish wrapper, such as
        :class:`~swarm_ros.local_links.LocalLinks`, is in place); return topic -> type."""
        index: dict[str, int] = {}  # topic -> its frame index
        for node in nodes:
            for pub in node.publishers:
                topic = pub.topic_name
                if topic in NOT_TAPPED:
                    continue
                if topic not in index:
                    index[topic] = len(index)
                    self.topics[topic] = _type_name(pub.msg_type)
                    announce = json.dumps([index[topic], topic, self.topics[topic]]).encode()
                    self._frames.append(_HEADER.pack(TOPIC, len(announce)) + announce)
                pub.publish = self._publisher(pub.publish, index[topic])
        return dict(self.topics)

    def _publisher(self, inner: Callable[[Any], None], index: int) -> Callable[[Any], None]:
        from rclpy.serialization import serialize_message

        frames, pack = self._frames, _HEADER.pack

        def publish(msg: Any) -> None:
            inner(msg)
            data = msg if isinstance(msg, bytes) else serialize_message(msg)
            frames.append(pack(index, len(data)))
            frames.append(data)

        return publish

    def flush(self) -> None:
        """Write what was published since the last flush (blocks while the pipe is full)."""
        if not self._frames:
            return
        chunk = b"".join(self._frames)
        self._frames.clear()
        if self.broken:
            return
        view = memoryview(chunk)
        try:
            while view:
                view = view[os.write(self._fd, view):]
        except (BrokenPipeError, OSError):
            self.broken = True  # the supervisor is gone: DDS carries on alone

    def close(self) -> None:
        self.flush()
        with contextlib.suppress(OSError):
            os.close(self._fd)


class TapReader:
    """The supervisor side of one host's tap: a thread reads the pipe and calls ``deliver``
    with lists of ``(topic, type, cdr_bytes)`` in publication order (from that thread)."""

    def __init__(self, fd: int, deliver: Callable[[list[tuple[str, str, bytes]]], None],
                 name: str = "tap") -> None:
        self._fd = fd
        self._deliver = deliver
        self.topics: list[tuple[str, str]] = []
        self.error: str | None = None
        self._thread = threading.Thread(target=self._read, name=name, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        pending = b""
        size = _HEADER.size
        unpack = _HEADER.unpack_from
        try:
            while True:
                chunk = os.read(self._fd, PIPE_BYTES)
                if not chunk:
                    return  # the host closed its end (it stopped, or died)
                data = pending + chunk if pending else chunk
                out: list[tuple[str, str, bytes]] = []
                at, end = 0, len(data)
                while end - at >= size:
                    index, length = unpack(data, at)
                    if end - at - size < length:
                        break
                    payload = data[at + size:at + size + length]
                    at += size + length
                    if index == TOPIC:
                        number, topic, msgtype = json.loads(payload)
                        if number != len(self.topics):
                            raise ValueError(f"topic {topic} announced as {number}")
                        self.topics.append((str(topic), str(msgtype)))
                    else:
                        topic, msgtype = self.topics[index]
                        out.append((topic, msgtype, payload))
                pending = data[at:]
                if out:
                    self._deliver(out)
        except (OSError, ValueError, IndexError) as exc:
            self.error = f"tap stream broken: {exc}"
        except Exception as exc:  # noqa: BLE001 - from deliver: said by the owner, not a traceback
            self.error = f"tap delivery failed: {exc!r}"
        finally:
            with contextlib.suppress(OSError):
                os.close(self._fd)

    def join(self, timeout_s: float) -> None:
        self._thread.join(timeout_s)
