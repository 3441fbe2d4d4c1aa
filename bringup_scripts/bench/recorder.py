"""``swarm bench recorder``: how many messages a second the recorder keeps, with zero drops.

P publisher processes offer R msgs/s in all (R/P each) on T topics (topic k belongs to publisher
k mod P) for S seconds; one recorder process records them into a bag, as ``swarm record`` does
(BagWriter, EventsExecutor, :class:`~bringup_scripts.bags.recorder.Recorder`, :func:`drain`); then the
bag is read back and every message is accounted for. Every process gets its DDS environment from
:func:`swarm_ros.dds.environment` and the bench's own domain.

- Messages: ``nav_msgs/msg/Odometry`` (the swarm's commonest; 724 B of CDR), pre-serialized with
  varied poses and twists so that chunks compress like real data, published raw with the
  swarm's state QoS (reliable, keep last 10: ``swarm_ros.qos.STATE``). ``header.stamp`` carries
  the sequence number (sec) and the publisher (nanosec), so that drops and duplicates are counted
  per publisher from the bag itself.
- Offered: what the publishers sent over the time they took (a publisher that cannot keep the
  pace falls behind: the offered rate then says so; after 2 S + 5 s it stops short). A reliable
  writer here never blocks: when the recorder or the transport falls behind, messages are lost,
  not delayed.
- Recorded: distinct messages in the bag over the time from the first publish to the last message
  the recorder took (so a recorder that falls behind and catches up later shows a lower rate);
  "backlog" is how long after the last publish it took the last message.
- CPU: cores used by the recorder process (from the start of publishing to its last message) and
  by the publishers (while publishing), with the load averages of the machine before and after.

``--smoke`` (small, for CI) exits 1 unless every message is in the bag exactly once.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import queue
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm_ros import dds

MSGTYPE = "nav_msgs/msg/Odometry"
TOPIC_PREFIX = "/bench_recorder/t"
STAMP = struct.Struct("<iI")  # header.stamp (sec, nanosec) after the 4-byte CDR encapsulation
POOL_SIZE = 256  # distinct pre-serialized messages per publisher
TICK_MS = 1.0  # publishers' pacing period: what is due is sent every tick, back to back
READY_TIMEOUT_S = 60.0
ACK_TIMEOUT_S = 10.0
DRAIN_QUIET_S = 0.3
WATCH_S = 0.005  # the recorder child notes the last message taken this often
BURST_GAP_S = 0.05  # dropped messages due further apart than this are counted as two bursts
DRAIN_MAX_S = 30.0
# Smoke: 1000 msgs/s keeps half a second of room in Fast DDS's default SHM port queue (512), so
# that a loaded CI machine pausing the recorder does not fail it (see the README figures).
SMOKE = {"rate": 1000.0, "seconds": 2.0, "publishers": 2, "topics": 4}
FULL = {"rate": 50000.0, "seconds": 10.0, "publishers": 2, "topics": 10}


class BenchError(RuntimeError):
    """The benchmark cannot be set up or did not complete."""


@dataclass(frozen=True)
class BenchConfig:
    rate: float  # total offered msgs/s
    seconds: float
    publishers: int
    topics: int
    domain_id: int
    reader_thread: bool = False
    history: int | None = None  # recorder's reader history per topic; None: the recorder's own
    tick_ms: float = TICK_MS
    publisher_nice: int = 0  # niceness of the publisher processes (the load, not what is measured)
    keep: Path | None = None  # keep the bag here

    @property
    def limit_s(self) -> float:
        """Publishers stop here even if they could not send their share (an overloaded machine)."""
        return 2 * self.seconds + 5.0

    @property
    def count(self) -> int:
        """Messages the publishers send in all."""
        return max(int(round(self.rate * self.seconds)), self.publishers)

    def topic_names(self, publisher: int | None = None) -> list[str]:
        width = len(str(self.topics - 1))
        names = [f"{TOPIC_PREFIX}{k:0{width}d}" for k in range(self.topics)]
        if publisher is None:
            return names
        return [t for k, t in enumerate(names) if k % self.publishers == publisher]

    def share(self, publisher: int) -> int:
        """Messages publisher ``publisher`` sends."""
        base, extra = divmod(self.count, self.publishers)
        return base + (publisher < extra)


def check_config(config: BenchConfig) -> None:
    if not config.rate > 0:
        raise BenchError(f"--rate must be > 0 msgs/s, got {config.rate:g}")
    if not config.seconds > 0:
        raise BenchError(f"--seconds must be > 0, got {config.seconds:g}")
    if config.publishers < 1:
        raise BenchError(f"--publishers must be >= 1, got {config.publishers}")
    if config.topics < config.publishers:
        raise BenchError(f"--topics ({config.topics}) must be >= --publishers "
                         f"({config.publishers}): every publisher owns its topics")
    if not 0 < config.tick_ms <= 1000:
        raise BenchError(f"--tick-ms must be in (0, 1000], got {config.tick_ms:g}")
    if not 0 <= config.publisher_nice <= 19:
        raise BenchError(f"--publisher-nice must be in 0..19, got {config.publisher_nice}")
    if config.history is not None and config.history < 1:
        raise BenchError(f"--history must be >= 1, got {config.history}")
    if config.count >= 2**31:
        raise BenchError(f"{config.count} messages do not fit the int32 sequence number")


@dataclass(frozen=True)
class BenchResult:
    offered: int  # messages sent
    offered_rate: float  # sent / the publishers' longest publishing time
    publish_s: float
    publishers_acked: bool
    recorded: int  # distinct bench messages in the bag
    recorded_rate: float  # recorded / recording_s
    recording_s: float  # first publish to the last message taken
    backlog_s: float
    drops: int
    duplicates: int
    topic_drops: dict[str, int]  # per topic: sent there (the publishers' counts) - in the bag there
    drops_due_s: tuple[float, float] | None  # when the first and last dropped message were due
    drop_bursts: int  # runs of dropped messages due less than BURST_GAP_S apart
    recorder_cpu_cores: float
    recorder_cpu_us: float  # recorder CPU per recorded message
    publisher_cpu_cores: float
    recorder_error: str
    load_before: tuple[float, float, float]
    load_after: tuple[float, float, float]
    idle_pct: float  # of the machine's CPU time while publishing (/proc/stat)
    steal_pct: float  # taken by the hypervisor for other machines


# ------------------------------------------------------------------------- the parent
class _Child:
    """A child process speaking in lines: we write commands to stdin and read its stdout."""

    def __init__(self, name: str, args: list[str], domain_id: int) -> None:
        self.name = name
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "bringup_scripts.bench.recorder", *args],
            env=dds.environment(domain_id), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        self.stderr: list[str] = []
        threading.Thread(target=self._pump, args=(self.proc.stdout, self.lines.put),
                         daemon=True).start()
        threading.Thread(target=self._pump, args=(self.proc.stderr, self.stderr.append),
                         daemon=True).start()

    @staticmethod
    def _pump(stream: Any, put: Any) -> None:
        for line in stream:
            put(line.rstrip("\n"))

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        with contextlib.suppress(BrokenPipeError, OSError):
            self.proc.stdin.write(line + "\n")
            self.proc.stdin.flush()

    def expect(self, prefix: str, deadline: float) -> str:
        """The next line starting with ``prefix``, before ``deadline`` (monotonic)."""
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise BenchError(f"{self.name}: no {prefix!r} in time{self._why()}")
            try:
                line = self.lines.get(timeout=min(left, 0.2))
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    raise BenchError(f"{self.name} exited ({self.proc.returncode}) before "
                                     f"{prefix!r}{self._why()}") from None
                continue
            if line.startswith(prefix):
                return line[len(prefix):].strip()

    def _why(self) -> str:
        tail = [x for x in self.stderr if x.strip()][-1:]
        return f": {tail[0]}" if tail else ""

    def cpu_s(self) -> float:
        """User + system CPU seconds of the process so far (Linux /proc)."""
        try:
            fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError, ValueError):
            return float("nan")

    def stop(self) -> None:
        """End the process, gently first: a killed DDS participant leaves its shared-memory
        segment behind in /dev/shm."""
        if self.proc.poll() is None:
            with contextlib.suppress(OSError):
                assert self.proc.stdin is not None
                self.proc.stdin.close()  # EOF: the recorder stops, drains and closes its bag
            self.proc.send_signal(signal.SIGINT)  # a publisher shuts rclpy down
            try:
                self.proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.proc.wait()


def run_bench(config: BenchConfig) -> BenchResult:
    """Run one measurement; see the module doc. BenchError if it could not complete."""
    check_config(config)
    from bringup_scripts.bags.files import BagError
    from bringup_scripts.bags.reader import read_raw

    work = Path(tempfile.mkdtemp(prefix="bench_recorder_"))
    bag = (config.keep or work / "bag").resolve()
    children: list[_Child] = []
    load_before = os.getloadavg()
    try:
        rec_args = ["recorder", str(bag), ",".join(config.topic_names())]
        if config.reader_thread:
            rec_args.append("--reader-thread")
        if config.history is not None:
            rec_args += ["--history", str(config.history)]
        recorder = _Child("recorder", rec_args, config.domain_id)
        children.append(recorder)
        deadline = time.monotonic() + READY_TIMEOUT_S
        recorder.expect("RECORDING", deadline)
        publishers = []
        for p in range(config.publishers):
            publishers.append(_Child(f"publisher {p}", [
                "publisher", str(p), ",".join(config.topic_names(p)), str(config.share(p)),
                repr(config.rate / config.publishers), repr(config.tick_ms / 1e3),
                repr(config.limit_s), str(config.publisher_nice)],
                config.domain_id))
        children += publishers
        for pub in publishers:
            pub.expect("READY", deadline)
        recorder.expect("MATCHED", deadline)
        # one start for every process: CLOCK_MONOTONIC is system-wide; CPU of the recorder from here
        go_monotonic, cpu_go, stat_go = time.monotonic(), recorder.cpu_s(), _cpu_stat()
        for child in (recorder, *publishers):
            child.send("GO")
        end = time.monotonic() + config.limit_s + ACK_TIMEOUT_S + 30.0
        reports = [json.loads(pub.expect("RESULT", end)) for pub in publishers]
        idle_pct, steal_pct = _idle_steal(stat_go, _cpu_stat())
        recorder.send("STOP")
        rec = json.loads(recorder.expect("RESULT", time.monotonic() + DRAIN_MAX_S + 30.0))
        recorder.proc.wait(timeout=30.0)
        load_after = os.getloadavg()
        # the bag read back: which (publisher, sequence) is on which topic
        seen: dict[str, set[tuple[int, int]]] = {t: set() for t in config.topic_names()}
        duplicates = 0
        try:
            for m in read_raw(bag):
                seq, publisher = STAMP.unpack_from(m.data, 4)
                key = (publisher, seq)
                on_topic = seen.setdefault(m.topic, set())
                if key in on_topic:
                    duplicates += 1
                on_topic.add(key)
        except BagError as exc:
            raise BenchError(f"the recorded bag is unreadable: {exc}") from None
        # what the publishers sent, topic by topic: message s of publisher p went to its topic
        # s mod (its topics); each publisher's own per-topic counts must agree
        expected: dict[str, set[tuple[int, int]]] = {t: set() for t in config.topic_names()}
        for p, r in enumerate(reports):
            names = config.topic_names(p)
            for s in range(r["sent"]):
                expected[names[s % len(names)]].add((p, s))
            if {t: len(expected[t]) for t in names} != r["per_topic"]:
                raise BenchError(f"publisher {p}'s own counts {r['per_topic']} disagree with "
                                 f"the messages it says it sent")
        missing = {t: expected[t] - seen.get(t, set()) for t in expected}
        topic_drops = {t: len(keys) for t, keys in missing.items()}
        recorded = sum(len(expected[t] & seen.get(t, set())) for t in expected)
        lost = [key for keys in missing.values() for key in keys]
        per_publisher_rate = config.rate / config.publishers
        due = sorted(s / per_publisher_rate for _, s in lost)
        drops_due_s = (due[0], due[-1]) if due else None
        drop_bursts = sum(1 for a, b in zip([-1.0, *due], due, strict=False) if b - a > BURST_GAP_S)
        recording_s = max(rec["last_monotonic"] - go_monotonic, 0.0)
        publish_s = max(r["elapsed_s"] for r in reports)
        sent = sum(r["sent"] for r in reports)
        last_publish = max(r["end_monotonic"] for r in reports)
        rec_cpu = rec["cpu_s"] - cpu_go
        return BenchResult(
            offered=sent, offered_rate=sent / publish_s if publish_s > 0 else 0.0,
            publish_s=publish_s, publishers_acked=all(r["acked"] for r in reports),
            recorded=recorded, recorded_rate=recorded / recording_s if recording_s > 0 else 0.0,
            recording_s=recording_s, backlog_s=max(0.0, rec["last_monotonic"] - last_publish),
            drops=sum(topic_drops.values()), duplicates=duplicates, topic_drops=topic_drops,
            drops_due_s=drops_due_s, drop_bursts=drop_bursts,
            recorder_cpu_cores=rec_cpu / max(recording_s, 1e-9),
            recorder_cpu_us=1e6 * rec_cpu / max(recorded, 1),
            publisher_cpu_cores=sum(r["cpu_s"] / max(r["elapsed_s"], 1e-9) for r in reports),
            recorder_error=rec.get("error", ""), load_before=load_before, load_after=load_after,
            idle_pct=idle_pct, steal_pct=steal_pct)
    finally:
        for child in children:
            child.stop()
        shutil.rmtree(work, ignore_errors=True)


def _cpu_stat() -> list[int]:
    """The machine's CPU time counters (first line of /proc/stat), [] where there is none."""
    try:
        return [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    except (OSError, ValueError, IndexError):
        return []


def _idle_steal(before: list[int], after: list[int]) -> tuple[float, float]:
    """Percent of CPU time idle (idle + iowait) and stolen between two /proc/stat samples."""
    if len(before) < 8 or len(after) < 8:
        return float("nan"), float("nan")
    delta = [b - a for a, b in zip(before[:8], after[:8], strict=True)]
    total = max(sum(delta), 1)
    return 100.0 * (delta[3] + delta[4]) / total, 100.0 * delta[7] / total


def format_result(config: BenchConfig, r: BenchResult) -> str:
    mode = "reader thread" if config.reader_thread else "executor callbacks"
    history = "default" if config.history is None else str(config.history)
    profile = Path(dds.environment(config.domain_id).get("FASTRTPS_DEFAULT_PROFILES_FILE", "?"))
    loss = 100.0 * r.drops / max(r.offered, 1)
    lines = [
        f"recorder bench: {config.publishers} publisher process(es), {config.topics} topics of "
        f"{MSGTYPE}, {config.count} msgs at {config.rate:g} msgs/s offered ({config.seconds:g} s, "
        f"sent every {config.tick_ms:g} ms"
        + (f", publishers at nice {config.publisher_nice}" if config.publisher_nice else "") + "); "
        f"recorder: {mode}, history {history}; DDS domain {config.domain_id}, profile "
        f"{profile.name}",
        f"offered:  {r.offered} msgs in {r.publish_s:.2f} s = {r.offered_rate:.0f} msgs/s"
        + ("" if r.publishers_acked else "  (not every message was acknowledged)")
        + ("" if r.offered == config.count else
           f"  (the publishers could not keep the pace: stopped at {config.limit_s:g} s)"),
        f"recorded: {r.recorded} msgs in {r.recording_s:.2f} s = {r.recorded_rate:.0f} msgs/s; "
        f"the last taken {r.backlog_s:.2f} s after the last publish",
        f"drops:    {r.drops} ({loss:.3f} %), duplicates {r.duplicates}" + (
            "; per topic (sent by the publishers - in the bag): " + ", ".join(
                f"{t} {n}" for t, n in r.topic_drops.items() if n)
            + (f"; the dropped messages were due {r.drops_due_s[0]:.2f} s to "
               f"{r.drops_due_s[1]:.2f} s after the start, in {r.drop_bursts} burst(s)"
               if r.drops_due_s else "")
            if r.drops else ""),
        f"duration: {r.publish_s:.2f} s publishing",
        f"CPU:      recorder {r.recorder_cpu_cores:.2f} cores ({r.recorder_cpu_us:.1f} us a "
        f"message), publishers "
        f"{r.publisher_cpu_cores:.2f} cores; load average {_load(r.load_before)} before, "
        f"{_load(r.load_after)} after ({os.cpu_count()} cores); while publishing the machine was "
        f"{r.idle_pct:.0f} % idle, {r.steal_pct:.0f} % stolen by the hypervisor",
    ]
    if r.recorder_error:
        lines.append(f"recorder error: {r.recorder_error}")
    lines.append(
        f"| {config.rate:g} | {config.publishers} x {config.topics // config.publishers}"
        f"{'+' if config.topics % config.publishers else ''} | {config.seconds:g} s | {mode} | "
        f"{r.offered_rate:.0f} | {r.recorded_rate:.0f} | {r.drops} | {r.recorder_cpu_cores:.2f} "
        f"({r.recorder_cpu_us:.1f} us/msg) | "
        f"{r.publisher_cpu_cores:.2f} | {r.load_before[0]:.1f} / {r.load_after[0]:.1f}, "
        f"{r.idle_pct:.0f} % idle, {r.steal_pct:.0f} % steal |")
    return "\n".join(lines)


def _load(load: Sequence[float]) -> str:
    return "/".join(f"{x:.1f}" for x in load)


# ------------------------------------------------------------------------- the children
def _stdin_lines() -> queue.Queue[str]:
    lines: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        for line in sys.stdin:
            lines.put(line.strip())
        lines.put("EOF")

    threading.Thread(target=pump, daemon=True).start()
    return lines


def _pool(publisher: int) -> list[bytearray]:
    """Pre-serialized odometry with varied poses and twists (seeded by the publisher)."""
    import numpy as np
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message

    rng = np.random.default_rng(publisher)
    pool = []
    for _ in range(POOL_SIZE):
        msg = Odometry()
        msg.header.frame_id, msg.child_frame_id = "world", f"robot_{publisher}/base_link"
        x, y, yaw, v, w = (float(a) for a in rng.normal(size=5))
        msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
        msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = float(np.sin(yaw / 2)), float(
            np.cos(yaw / 2))
        msg.twist.twist.linear.x, msg.twist.twist.angular.z = v, w
        pool.append(bytearray(serialize_message(msg)))
    return pool


def _publisher_main(publisher: int, topic_list: str, count: int, rate: float, tick_s: float,
                    limit_s: float, nice: int = 0) -> int:
    dds.configure()  # the parent's environment already holds the domain
    if nice > 0:
        os.nice(nice)
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.duration import Duration

    from swarm_ros import qos

    commands = _stdin_lines()
    rclpy.init()
    node = rclpy.create_node(f"bench_publisher_{publisher}")
    try:
        pubs = [node.create_publisher(Odometry, t, qos.STATE) for t in topic_list.split(",")]
        pool = _pool(publisher)
        deadline = time.monotonic() + READY_TIMEOUT_S
        while any(p.get_subscription_count() == 0 for p in pubs):
            if time.monotonic() > deadline:
                print("NO SUBSCRIBER", flush=True)
                return 1
            time.sleep(0.01)
        print("READY", flush=True)
        if commands.get(timeout=READY_TIMEOUT_S + 30.0) != "GO":
            return 1
        n_pubs, pack, sent = len(pubs), STAMP.pack_into, 0
        # serialized CDR straight to rmw (what Publisher.publish(bytes) calls, without its
        # isinstance checks: 3.5 of 14 us a message here), so that the load is cheap to make
        publish = [p.handle.publish_raw for p in pubs]
        cpu0, t0 = time.process_time(), time.monotonic()
        while sent < count and time.monotonic() - t0 < limit_s:
            due = min(count, int((time.monotonic() - t0) * rate) + 1)
            while sent < due:
                buf = pool[sent % POOL_SIZE]
                pack(buf, 4, sent, publisher)
                publish[sent % n_pubs](bytes(buf))
                sent += 1
            pause = tick_s - (time.monotonic() - t0) % tick_s
            if sent < count:
                time.sleep(pause)
        elapsed, cpu = time.monotonic() - t0, time.process_time() - cpu0
        end_monotonic = time.monotonic()  # CLOCK_MONOTONIC: one clock for all processes
        acked = all(p.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S)) for p in pubs)
        names = topic_list.split(",")
        per_topic = {t: sent // n_pubs + (k < sent % n_pubs) for k, t in enumerate(names)}
        print("RESULT " + json.dumps({"sent": sent, "elapsed_s": elapsed, "cpu_s": cpu,
                                      "end_monotonic": end_monotonic, "acked": acked,
                                      "per_topic": per_topic}), flush=True)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _recorder_main(bag: str, topic_list: str, reader_thread: bool, history: int | None) -> int:
    dds.configure()
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor

    from bringup_scripts.bags.files import BagError
    from bringup_scripts.bags.recorder import Recorder, drain
    from bringup_scripts.bags.writer import BagWriter

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops us with STOP
    commands = _stdin_lines()
    topic_names = topic_list.split(",")
    writer = BagWriter(bag, flush_period_s=0.5)
    context = Context()
    rclpy.init(context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    executor = EventsExecutor(context=context)
    recorder = None
    try:
        options: dict[str, Any] = {}  # only what is asked, so older recorders run too
        if reader_thread:
            options["reader_thread"] = True
        if history is not None:
            options["history_depth"] = history
        recorder = Recorder(writer, dict.fromkeys(topic_names, MSGTYPE), discovery_period_s=0.2,
                            flush_period_s=0.5, only=set(topic_names), context=context, **options)
        executor.add_node(recorder)
        print("RECORDING", flush=True)
        # until the start: match, register the topics, wait for GO (or a stop)
        matched, command = False, ""
        while command not in ("GO", "STOP", "EOF"):
            executor.spin_once(timeout_sec=0.02)
            if not matched and not recorder.unmatched():
                matched = True
                # the topics into the bag before the start, as swarm run does (not at the
                # first message, while the publishers already send)
                if hasattr(recorder, "register_expected"):
                    recorder.register_expected()
                print("MATCHED", flush=True)
            with contextlib.suppress(queue.Empty):
                command = commands.get_nowait()
        # recording: this thread runs the loop of swarm record (spin_once, nothing else a
        # message); a watcher notes every WATCH_S when the last message was taken (and the CPU
        # used by then), and waits for the stop
        last = {"count": recorder.received, "t": 0.0, "cpu": 0.0}
        stop = threading.Event()

        def watch() -> None:
            while True:
                try:
                    line = commands.get(timeout=WATCH_S)
                except queue.Empty:
                    line = ""
                if recorder.received != last["count"]:
                    last.update(count=recorder.received, t=time.monotonic(),
                                cpu=time.process_time())
                if line in ("STOP", "EOF"):
                    stop.set()
                    return

        if command == "GO":
            watcher = threading.Thread(target=watch, name="bench-watch", daemon=True)
            watcher.start()
            while not stop.is_set():
                executor.spin_once(timeout_sec=0.05)
            watcher.join()
        last_count, t_last, cpu_last = int(last["count"]), last["t"], last["cpu"]
        error: Exception | None = None
        try:
            drain(executor, recorder, DRAIN_QUIET_S, DRAIN_MAX_S)
        except BagError as exc:  # the reader thread stopped on an error
            error = exc
        if recorder.received != last_count:
            t_last, cpu_last = time.monotonic() - DRAIN_QUIET_S, time.process_time()
        print("RESULT " + json.dumps({
            "received": recorder.received, "cpu_s": cpu_last, "last_monotonic": t_last,
            "error": "" if error is None else repr(error)}),
            flush=True)
        return 0
    finally:
        executor.shutdown()
        if recorder is not None:
            recorder.destroy_node()
        writer.close()
        rclpy.try_shutdown(context=context)


# ------------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``swarm bench recorder`` (on the ``swarm bench`` parser)."""
    parser.add_argument("--rate", type=float, default=None,
                        help=f"msgs/s offered in all (default {FULL['rate']:g}; smoke "
                             f"{SMOKE['rate']:g})")
    parser.add_argument("--seconds", type=float, default=None,
                        help=f"publishing time (default {FULL['seconds']:g}; smoke "
                             f"{SMOKE['seconds']:g})")
    parser.add_argument("--publishers", type=int, default=None,
                        help=f"publisher processes (default {FULL['publishers']})")
    parser.add_argument("--topics", type=int, default=None,
                        help=f"topics, spread over the publishers (default {FULL['topics']}; "
                             f"smoke {SMOKE['topics']})")
    parser.add_argument("--smoke", action="store_true",
                        help="small and quick (CI); exit 1 unless every message is recorded once")
    parser.add_argument("--reader-thread", action="store_true",
                        help="the recorder takes messages in its own thread (Recorder(reader_thread"
                             "=True)) instead of executor callbacks (what swarm record does)")
    parser.add_argument("--history", type=int, default=None,
                        help="recorder reader history per topic (default: the recorder's)")
    parser.add_argument("--tick-ms", type=float, default=TICK_MS,
                        help="publishers send what is due every TICK_MS, back to back (default "
                             f"{TICK_MS:g}; a swarm publishes in bursts, one per clock tick)")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="DDS domain of the bench (default: one derived from the process id)")
    parser.add_argument("--keep", type=Path, default=None, help="keep the bag in this directory")
    parser.add_argument("--publisher-nice", type=int, default=0, metavar="N",
                        help="run the publisher processes at niceness N (default 0): on a machine "
                             "with fewer cores than busy processes, the load generators then do "
                             "not take the CPU the recorder (what is measured) needs")


def config_from_args(args: argparse.Namespace) -> BenchConfig:
    base = SMOKE if args.smoke else FULL

    def pick(name: str) -> Any:
        value = getattr(args, name)
        return base[name] if value is None else value

    domain = args.domain_id
    if domain is None:
        domain = dds.test_domains(os.getpid(), size=1)[0]
    return BenchConfig(rate=float(pick("rate")), seconds=float(pick("seconds")),
                       publishers=int(pick("publishers")), topics=int(pick("topics")),
                       domain_id=int(domain), reader_thread=args.reader_thread,
                       history=args.history, tick_ms=args.tick_ms, keep=args.keep,
                       publisher_nice=args.publisher_nice)


def run(args: argparse.Namespace) -> int:
    """``swarm bench recorder``: print the figures; with ``--smoke``, 1 if anything was lost."""
    try:
        config = config_from_args(args)
        if config.keep is not None and config.keep.exists():
            raise BenchError(f"--keep {config.keep}: already exists")
        result = run_bench(config)
    except (BenchError, dds.DdsConfigError) as exc:
        print(f"swarm: error: {exc}", file=sys.stderr)
        return 2
    print(format_result(config, result), flush=True)
    complete = (result.drops == 0 and result.duplicates == 0 and result.publishers_acked
                and not result.recorder_error and result.recorded == config.count)
    return 1 if args.smoke and not complete else 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["publisher"] and len(argv) in (7, 8):
        return _publisher_main(int(argv[1]), argv[2], int(argv[3]), float(argv[4]),
                               float(argv[5]), float(argv[6]), int((argv + ["0"])[7]))
    if argv[:1] == ["recorder"] and len(argv) >= 3:
        extra = argparse.ArgumentParser(prog="bench_recorder recorder")
        extra.add_argument("--reader-thread", action="store_true")
        extra.add_argument("--history", type=int, default=None)
        opts = extra.parse_args(argv[3:])
        return _recorder_main(argv[1], argv[2], opts.reader_thread, opts.history)
    parser = argparse.ArgumentParser(prog="swarm bench recorder", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
