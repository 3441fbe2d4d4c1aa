"""Bags as first-class: recorder signals, replay timing, replay into live followers, live view."""
from __future__ import annotations

import asyncio
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, swarm
from rosbags.highlevel import AnyReader

from bringup_scripts.bags.files import BagError
from bringup_scripts.bags.reader import bag_message_counts, read_messages, read_raw
from bringup_scripts.bags.recover import recover_bag
from swarm_ros import dds

pytestmark = pytest.mark.graph
TOPIC = "/seq/test"
PUBLISHER = REPO / "tests" / "tools" / "seq_publisher.py"


def start(args: list[str], domain: int) -> subprocess.Popen:
    return subprocess.Popen(args, env=dds.environment(domain), cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def stop(*procs: subprocess.Popen) -> None:
    """Kill whichever of ``procs`` is still running, and reap it."""
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def wait_for_line(proc: subprocess.Popen, prefix: str, timeout: float = 30.0) -> str:
    """Read the process's stdout until a line starting with ``prefix`` (bounded)."""
    found: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith(prefix):
                found.append(line)
                return

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(timeout)
    assert found, f"no {prefix!r} line within {timeout} s"
    return found[0]


def recorded_sequence(bag: Path) -> np.ndarray:
    return np.array([m.message.vector.x for m in read_messages(bag, [TOPIC])], dtype=int)


def recorder(bag: Path, domain: int) -> subprocess.Popen:
    proc = start([sys.executable, "-m", "bringup_scripts.cli", "record", str(bag), "--topics",
                  TOPIC, "--quiet"], domain)
    wait_for_line(proc, "RECORDING")
    return proc


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_no_message_lost_on_sigint_or_sigterm(tmp_path: Path, domain_id: int, sig: int) -> None:
    bag = tmp_path / "bag"
    rec = recorder(bag, domain_id)
    pub = start([sys.executable, str(PUBLISHER), TOPIC, "3000", "1500"], domain_id)
    try:
        done = wait_for_line(pub, "DONE", timeout=60)
        assert "acked" in done and "not-acked" not in done  # delivered to the recorder
        rec.send_signal(sig)
        rec.communicate(timeout=30)
    finally:
        stop(rec, pub)
    assert rec.returncode == 0
    seq = recorded_sequence(bag)
    print(f"{signal.Signals(sig).name}: published 3000, recorded {len(seq)}")
    np.testing.assert_array_equal(seq, np.arange(3000))
    with AnyReader([bag]) as reader:  # closed properly: the summary and metadata are complete
        assert reader.message_count == 3000


def test_signal_mid_stream_keeps_a_gapless_prefix(tmp_path: Path, domain_id: int) -> None:
    bag = tmp_path / "bag"
    rec = recorder(bag, domain_id)
    pub = start([sys.executable, str(PUBLISHER), TOPIC, "20000", "2000"], domain_id)
    try:
        line = wait_for_line(pub, "SENT 2000", timeout=60)
        assert line
        rec.send_signal(signal.SIGTERM)
        rec.communicate(timeout=30)
    finally:
        stop(rec, pub)
    seq = recorded_sequence(bag)
    assert len(seq) >= 2000
    np.testing.assert_array_equal(seq, np.arange(len(seq)))  # nothing lost in between


@pytest.mark.realtime  # how much a SIGKILL loses is a matter of wall time
def test_sigkill_loses_at_most_one_second(tmp_path: Path, domain_id: int) -> None:
    bag = tmp_path / "bag"
    rec = recorder(bag, domain_id)
    pub = start([sys.executable, str(PUBLISHER), TOPIC, "20000", "1000"], domain_id)
    sent: list[tuple[int, float]] = []
    try:
        assert pub.stdout is not None
        for line in pub.stdout:
            if line.startswith("SENT"):
                _, seq, wall = line.split()
                sent.append((int(seq), float(wall)))
                if int(seq) >= 4000:
                    break
        killed_at = time.time()
        rec.kill()
        rec.wait(10)
    finally:
        stop(rec, pub)
    with pytest.raises(BagError, match="recover"):
        bag_message_counts(bag)  # no summary: the file was cut
    recovered = recover_bag(bag)
    seq = recorded_sequence(bag)
    np.testing.assert_array_equal(seq, np.arange(len(seq)))
    must_have = max(s for s, wall in sent if wall <= killed_at - 1.0)
    lost_s = (sent[-1][0] - len(seq)) / 1000.0
    print(f"SIGKILL: recovered {recovered} messages, {lost_s:.2f} s of data lost")
    assert len(seq) > must_have
    with AnyReader([bag]) as reader:
        assert reader.message_count == len(seq)


@pytest.fixture(scope="module")
def recorded_triangle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from bringup_scripts.testing import next_domain

    out = tmp_path_factory.mktemp("src")
    proc = swarm("run", "triangle.yaml", "--duration", "20", "--lockstep", "--out", str(out),
                 "--name", "src", "--quiet", domain=next_domain())
    assert proc.returncode == 0, proc.stderr
    return out / "src"


@pytest.mark.realtime  # replay pacing is wall-clock behaviour
@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_replay_keeps_the_recorded_timing(recorded_triangle: Path, domain_id: int,
                                         rate: float) -> None:
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    recorded = np.array([m.log_time_ns for m in read_raw(recorded_triangle, ["/leader/odom"])])
    recorded = recorded[:250] / 1e9  # the first 5 s
    dds.configure(domain_id)
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("replay_probe", context=context)
    arrivals: list[float] = []
    node.create_subscription(Odometry, "/leader/odom", lambda _: arrivals.append(time.monotonic()),
                             100)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    replay = start([sys.executable, "-m", "bringup_scripts.cli", "replay", str(recorded_triangle),
                    "--topics", "/leader/odom", "--rate", str(rate), "--quiet"], domain_id)
    try:
        deadline = time.monotonic() + 60
        while len(arrivals) < len(recorded) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        replay.kill()
        replay.wait()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    got = np.array(arrivals[:len(recorded)])
    assert len(got) == len(recorded)
    # the first messages of a stream may land together while the new publisher is matched by the
    # subscriber's executor; judge the timing from the 10th message on
    got, recorded = got[10:], recorded[10:]
    expected_spacing = np.diff(recorded) / rate
    spacing = np.diff(got)
    print(f"rate {rate}: median spacing {np.median(spacing) * 1e3:.2f} ms "
          f"(recorded {np.median(expected_spacing) * 1e3:.2f} ms), span {got[-1] - got[0]:.3f} s "
          f"(recorded {(recorded[-1] - recorded[0]) / rate:.3f} s)")
    assert np.median(spacing) == pytest.approx(np.median(expected_spacing), rel=0.05)
    assert got[-1] - got[0] == pytest.approx((recorded[-1] - recorded[0]) / rate, rel=0.05)


@pytest.mark.realtime  # live followers on a replayed clock keep up only on a quiet machine
def test_recorded_leader_replayed_into_live_followers(recorded_triangle: Path, tmp_path: Path,
                                                     domain_id: int) -> None:
    """The followers run live, hear a replayed leader (and its clock), and hold formation."""
    live = start([sys.executable, "-m", "bringup_scripts.cli", "run", "triangle.yaml",
                  "--robots", "f1,f2,f3", "--external-clock", "--duration", "20", "--out",
                  str(tmp_path), "--name", "live", "--json"], domain_id)
    try:
        assert live.stderr is not None
        deadline = time.monotonic() + 60
        for line in live.stderr:
            if "waiting for the external /clock" in line:
                break
            assert time.monotonic() < deadline, "the live followers never came up"
        # the leader's odometry is heard by f1's observer and by the live run's recorder
        replayed = swarm("replay", str(recorded_triangle), "--topics", "/clock", "/leader/odom",
                         "--wait-for", "/leader/odom=2", domain=domain_id, timeout=120)
        assert replayed.returncode == 0, replayed.stderr
        out, _ = live.communicate(timeout=120)
    finally:
        if live.poll() is None:
            live.kill()
            live.wait()
    assert live.returncode == 0
    m = json.loads(out)
    counts = bag_message_counts(tmp_path / "live")
    assert counts["/leader/odom"] == bag_message_counts(recorded_triangle)["/leader/odom"]
    assert m["followers"] == ["f1", "f2", "f3"]
    for f, obs in m["observer_error"].items():
        assert obs["position_m_rms_after_2s"] <= 0.03, f
    print("live followers on a replayed leader: formation RMSE after 10 s",
          m["formation_rmse_after_10s_m"])
    assert m["formation_rmse_after_10s_m"] <= 0.1


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_swarm_run_serves_foxglove_to_a_real_client(tmp_path: Path, domain_id: int) -> None:
    from test_live_view import Client, decode

    port = free_port()
    run = start([sys.executable, "-m", "bringup_scripts.cli", "run", "triangle.yaml", "--duration",
                 "15", "--lockstep", "--speed", "1", "--foxglove", str(port), "--out",
                 str(tmp_path), "--name", "fox"], domain_id)

    async def watch() -> tuple[dict, list]:
        deadline = time.monotonic() + 30
        while True:
            try:
                client = await Client.connect(port)
                break
            except OSError:
                assert time.monotonic() < deadline, "the Foxglove server never came up"
                await asyncio.sleep(0.2)
        await client.until_advertised({"/leader/odom", "/swarm/markers", "/f2/leader_estimate"})
        await client.subscribe(1, "/leader/odom")
        await client.subscribe(2, "/swarm/markers")
        got = await client.messages(30, timeout_s=20)
        await client.ws.close()
        return client.channels, got

    try:
        channels, got = asyncio.run(watch())
    finally:
        run.send_signal(signal.SIGINT)
        run.communicate(timeout=60)
    assert {1, 2} <= {sub for sub, _, _ in got}
    odom = next(p for sub, _, p in got if sub == 1)
    msg = decode(channels["/leader/odom"], odom)
    assert msg.header.frame_id == "world"
    # the first picture may come before every robot's first odometry: the fullest one counts
    pictures = [decode(channels["/swarm/markers"], p) for sub, _, p in got if sub == 2]
    assert max(len(m.markers) for m in pictures) > 10
