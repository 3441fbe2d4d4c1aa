"""Run a command in a network namespace of its own and count every packet it sends off loopback.

The namespace has ``lo`` and one fake external interface, ``ext0`` (a veth pair ``ext0`` <->
``ext0peer``, address 192.0.2.1/24 from the documentation range TEST-NET-1, RFC 5737, and the
default route, so multicast and any non-loopback unicast leave through it): a misconfigured DDS
*would* send there. Nothing leaves the namespace; the peer end has no address. IPv6 is off in the
namespace, so the kernel itself sends nothing (no router solicitations, no MLD): any packet seen
on ``ext0``/``ext0peer`` comes from the command.

While the command runs, raw ``AF_PACKET`` sockets capture on every interface, and the UDP socket
table of the namespace (``/proc/net/udp``, ``/proc/net/udp6``: only this namespace's sockets, so
only the command's) is sampled every 0.1 s.

As a library (from the tests): :func:`unavailable` says why it cannot run here (or ``None``), and
:func:`run_captured` runs a command and returns a :class:`Capture`. As a script, ``netns.py probe``
and ``netns.py inner OUT.json SETTLE_S TIMEOUT_S -- CMD...`` are what runs inside the namespace.
"""
from __future__ import annotations

import functools
import json
import os
import select
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

FAKE_INTERFACE = "ext0"
FAKE_PEER = "ext0peer"
FAKE_ADDRESS = "192.0.2.1/24"  # TEST-NET-1: documentation only, and on a veth that goes nowhere
_ETH_P_ALL = 0x0003
_PACKET_OUTGOING = 4
_SAMPLES = 20  # packet summaries kept per interface


@dataclass(frozen=True)
class InterfaceCount:
    """Packets seen on one interface: all, those the namespace sent, those carrying RTPS."""

    packets: int
    outgoing: int
    rtps: int
    igmp: int
    samples: tuple[str, ...]


@dataclass(frozen=True)
class Capture:
    """What a command did in its namespace."""

    returncode: int
    stdout: str
    stderr: str
    interfaces: Mapping[str, InterfaceCount]
    baseline_off_loopback: int  # packets on non-loopback interfaces before the command started
    udp_sockets: frozenset[tuple[str, int, str]]  # (address, port, owner) of every UDP socket seen

    @property
    def off_loopback(self) -> int:
        """Packets seen on any interface but ``lo``, while the command ran."""
        return sum(c.packets for name, c in self.interfaces.items() if name != "lo")

    @property
    def sent_off_loopback(self) -> int:
        """Packets the namespace sent out of the fake external interface."""
        return self.interfaces[FAKE_INTERFACE].outgoing

    def summary(self) -> str:
        lines = [f"{name}: {c.packets} packets ({c.outgoing} sent, {c.rtps} RTPS, {c.igmp} IGMP)"
                 for name, c in sorted(self.interfaces.items())]
        lines.append("UDP sockets: " + ", ".join(f"{h}:{p} ({o})" for h, p, o in sorted(self.udp_sockets)))
        return "\n".join(lines)


class NetnsError(RuntimeError):
    """The namespace could not be set up or the capture did not report."""


# -- library side (outside the namespace) ------------------------------------------------------------

def _unshare_prefix() -> list[str]:
    # As root a plain network namespace; otherwise a user namespace maps us to root in it.
    return ["unshare", "--net"] if os.geteuid() == 0 else ["unshare", "--map-root-user", "--net"]


@functools.lru_cache(maxsize=1)
def unavailable() -> str | None:
    """Why a namespace with a veth pair and a raw capture cannot be had here, or ``None``."""
    if not sys.platform.startswith("linux"):
        return f"network namespaces are Linux-only (platform {sys.platform})"
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return f"'{tool}' not found (util-linux / iproute2)"
    try:
        proc = subprocess.run([*_unshare_prefix(), sys.executable, __file__, "probe"],
                              capture_output=True, text=True, timeout=30)
    except subprocess.TimeoutExpired:
        return "the namespace probe did not answer within 30 s"
    if proc.returncode != 0 or proc.stdout.strip() != "ok":
        why = (proc.stderr.strip().splitlines() or [f"exit code {proc.returncode}"])[-1]
        return f"cannot make a network namespace with a veth pair and a raw capture: {why}"
    return None


def run_captured(cmd: Sequence[str], env: Mapping[str, str], cwd: str | Path, timeout: float = 120.0,
                 settle_s: float = 0.5) -> Capture:
    """Run ``cmd`` (environment ``env``) in a fresh namespace, capturing on every interface."""
    with tempfile.TemporaryDirectory(prefix="netns_") as tmp:
        out = Path(tmp) / "capture.json"
        argv = [*_unshare_prefix(), sys.executable, __file__, "inner", str(out), str(settle_s),
                str(timeout), "--", *cmd]
        try:
            proc = subprocess.run(argv, env=dict(env), cwd=cwd, capture_output=True, text=True,
                                  timeout=timeout + 30)
        except subprocess.TimeoutExpired:
            raise NetnsError(f"the namespace runner did not finish within {timeout + 30:.0f} s") from None
        if not out.is_file():
            raise NetnsError(f"the namespace runner exited with {proc.returncode} without a report: "
                             f"{proc.stderr.strip()[-2000:]}")
        raw = json.loads(out.read_text())
    return Capture(
        returncode=raw["returncode"], stdout=raw["stdout"], stderr=raw["stderr"],
        interfaces={name: InterfaceCount(c["packets"], c["outgoing"], c["rtps"], c["igmp"],
                                         tuple(c["samples"]))
                    for name, c in raw["interfaces"].items()},
        baseline_off_loopback=raw["baseline_off_loopback"],
        udp_sockets=frozenset((h, p, o) for h, p, o in raw["udp_sockets"]),
    )


# -- namespace side ----------------------------------------------------------------------------------

def _sh(*args: str) -> None:
    proc = subprocess.run(args, capture_output=True, text=True)
    if proc.returncode != 0:
        raise NetnsError(f"{' '.join(args)}: {proc.stderr.strip()}")


def _setup() -> None:
    """lo up, IPv6 off, the veth pair with an address and the default route."""
    for scope in ("all", "default"):
        Path(f"/proc/sys/net/ipv6/conf/{scope}/disable_ipv6").write_text("1")
    _sh("ip", "link", "set", "lo", "up")
    _sh("ip", "link", "add", FAKE_INTERFACE, "type", "veth", "peer", "name", FAKE_PEER)
    _sh("ip", "addr", "add", FAKE_ADDRESS, "dev", FAKE_INTERFACE)
    _sh("ip", "link", "set", FAKE_INTERFACE, "multicast", "on", "up")
    _sh("ip", "link", "set", FAKE_PEER, "up")
    _sh("ip", "route", "add", "default", "dev", FAKE_INTERFACE)


def _describe(frame: bytes) -> tuple[str, bool, bool]:
    """(summary, carries RTPS, is IGMP) of one Ethernet frame."""
    if len(frame) < 34 or frame[12:14] != b"\x08\x00":
        return f"ethertype 0x{frame[12:14].hex()} {len(frame)} B", False, False
    ip = frame[14:]
    header = (ip[0] & 0x0F) * 4
    proto = ip[9]
    src, dst = socket.inet_ntoa(ip[12:16]), socket.inet_ntoa(ip[16:20])
    if proto == 17 and len(ip) >= header + 8:
        sport, dport = struct.unpack("!HH", ip[header:header + 4])
        rtps = ip[header + 8:header + 12] == b"RTPS"
        return f"UDP {src}:{sport} -> {dst}:{dport}{' RTPS' if rtps else ''}", rtps, False
    if proto == 2:
        return f"IGMP {src} -> {dst}", False, True
    return f"IP proto {proto} {src} -> {dst}", False, False


@dataclass
class _Tally:
    packets: int = 0
    outgoing: int = 0
    rtps: int = 0
    igmp: int = 0
    samples: list[str] = field(default_factory=list)


class _Sniffer:
    """One raw socket per interface; counts until stopped."""

    def __init__(self) -> None:
        self.sockets: dict[socket.socket, str] = {}
        for _, name in socket.if_nameindex():
            s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(_ETH_P_ALL))
            s.bind((name, 0))
            self.sockets[s] = name
        self.counts = {name: _Tally() for name in self.sockets.values()}
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        while not self.stop.is_set():
            ready, _, _ = select.select(list(self.sockets), [], [], 0.05)
            for s in ready:
                frame, address = s.recvfrom(65535)
                name = self.sockets[s]
                outgoing = address[2] == _PACKET_OUTGOING
                if name == "lo" and outgoing:
                    continue  # lo shows every packet twice: count it once, as received
                c = self.counts[name]
                text, rtps, igmp = _describe(frame)
                c.packets += 1
                c.outgoing += outgoing
                c.rtps += rtps
                c.igmp += igmp
                if len(c.samples) < _SAMPLES:
                    c.samples.append(("sent " if outgoing else "received ") + text)

    def off_loopback(self) -> int:
        return sum(c.packets for name, c in self.counts.items() if name != "lo")

    def reset(self) -> None:
        self.counts = {name: _Tally() for name in self.counts}


def _socket_owners() -> dict[str, str]:
    """Socket inode -> the name of the process holding it (first two words of its command line)."""
    owners = {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            words = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            name = " ".join(Path(w.decode()).name if i == 0 else w.decode()
                            for i, w in enumerate(words[:4]) if w)
            for fd in os.listdir(f"/proc/{pid}/fd"):
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
                if link.startswith("socket:["):
                    owners[link[8:-1]] = name
        except OSError:
            continue  # exited meanwhile
    return owners


def _udp_sockets(owners: dict[str, str]) -> set[tuple[str, int, str]]:
    """(local address, port, owner) of the namespace's UDP sockets; ``owners`` caches inodes."""
    found = set()
    for table, v6 in (("/proc/net/udp", False), ("/proc/net/udp6", True)):
        try:
            rows = Path(table).read_text().splitlines()[1:]
        except FileNotFoundError:
            continue
        for row in rows:
            fields = row.split()
            address, port = fields[1].split(":")
            raw = bytes.fromhex(address)
            if v6:  # four little-endian 32-bit words
                words = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
                host = socket.inet_ntop(socket.AF_INET6, words)
            else:
                host = socket.inet_ntoa(raw[::-1])
            inode = fields[9]
            if inode not in owners:
                owners.update(_socket_owners())
                owners.setdefault(inode, "owner gone")
            found.add((host, int(port, 16), owners.get(inode, "?")))
    return found


def _inner(out: Path, settle_s: float, timeout: float, cmd: list[str]) -> int:
    _setup()
    sniffer = _Sniffer()
    sniffer.thread.start()
    time.sleep(settle_s)  # anything the kernel sends on its own would show here
    baseline = sniffer.off_loopback()
    sniffer.reset()
    sockets: set[tuple[str, int, str]] = set()
    owners: dict[str, str] = {}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    done = threading.Event()
    result: dict[str, str] = {}

    def communicate() -> None:
        try:
            result["stdout"], result["stderr"] = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            result["stdout"], result["stderr"] = proc.communicate()
            result["stderr"] += f"\n[netns] killed after {timeout} s"
        done.set()

    threading.Thread(target=communicate, daemon=True).start()
    while not done.wait(0.1):
        sockets |= _udp_sockets(owners)
    time.sleep(settle_s)  # late packets of processes that just exited
    sniffer.stop.set()
    sniffer.thread.join(timeout=5)
    out.write_text(json.dumps({
        "returncode": proc.returncode, "stdout": result["stdout"][-20000:],
        "stderr": result["stderr"][-20000:],
        "interfaces": {name: asdict(c) for name, c in sniffer.counts.items()},
        "baseline_off_loopback": baseline, "udp_sockets": sorted(sockets),
    }))
    return 0


def main(argv: list[str]) -> int:
    if argv[:1] == ["probe"]:
        try:
            _setup()
            _Sniffer()
        except (OSError, NetnsError) as exc:
            print(exc, file=sys.stderr)
            return 1
        print("ok")
        return 0
    if len(argv) >= 5 and argv[0] == "inner" and argv[4] == "--":
        return _inner(Path(argv[1]), float(argv[2]), float(argv[3]), argv[5:])
    print("usage: netns.py probe | inner OUT.json SETTLE_S TIMEOUT_S -- CMD...", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
