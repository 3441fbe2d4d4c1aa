"""The DDS environment of every process this project starts: loopback only, one place.

Fast DDS multicasts discovery on every interface by default. Every process the project starts
calls :func:`configure` (or gets :func:`environment` when spawned) before rclpy creates a context:

- ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
- ``FASTRTPS_DEFAULT_PROFILES_FILE`` = the shipped ``localhost.xml`` (every socket on 127.0.0.1;
  this Fast DDS ignores the ``FASTDDS_`` spelling)

A user running one swarm over several hosts sets ``SWARM_DDS_PROFILE`` to their own Fast DDS
profile (initial peers or a discovery server); then the project leaves discovery to that profile.

DDS-Security (SROS2 enclaves) cannot be had with the PyPI Jazzy wheels: Fast DDS and
rmw_fastrtps are built without it (docs/security.md). Asking for it (``SWARM_DDS_SECURITY``, or
``ROS_SECURITY_ENABLE=true``, which would fail in every node or, Permissive without an enclave,
run unsecured) raises :class:`DdsConfigError` instead of running a swarm that is not secure.
"""
from __future__ import annotations

import hashlib
import os
import socket
import sys
import time
from collections.abc import Callable, Mapping, MutableMapping
from pathlib import Path

LOOPBACK_PROFILE = Path(__file__).with_name("localhost.xml")
USER_PROFILE_VARIABLE = "SWARM_DDS_PROFILE"
SECURITY_VARIABLE = "SWARM_DDS_SECURITY"
MAX_DOMAIN_ID = 232  # Fast DDS port arithmetic on Linux
MAX_PROCESSES_PER_HOST = 32  # participants per peer address that unicast discovery reaches
# UDP socket buffers of the multi-host profile: with the OS default (208 KiB) a lockstep triangle
# over the two-host test link overflowed the receive buffers (RcvbufErrors, up to 369 datagrams a
# 20 s run), and a few samples were gone from the writers' 10-deep history before a repair came.
# Linux grants at most net.core.rmem_max / wmem_max (docs/multi_host.md).
SOCKET_BUFFER_BYTES = 4 * 1024 * 1024
INTERFACE_WAIT_S = 10.0  # how long configure() waits for the profile's interfaces to come up


class DdsConfigError(RuntimeError):
    """The DDS environment cannot be set up as asked."""


def environment(domain_id: int | None = None, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment variables (a copy of ``base``, default ``os.environ``) with DDS configured."""
    env = dict(os.environ if base is None else base)
    _apply(env, domain_id)
    return env


def configure(domain_id: int | None = None, wait_s: float = INTERFACE_WAIT_S) -> None:
    """Configure DDS for this process; call before ``rclpy.init``. Waits (up to ``wait_s``) for
    the interfaces the profile allows to be up: see :func:`await_interfaces`."""
    _apply(os.environ, domain_id)
    await_interfaces(Path(os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"]), wait_s)


# -- the profile's interfaces ------------------------------------------------------------------
# Fast DDS picks its interfaces once, when a participant is created: an interface the profile
# allows that is down or has no carrier yet ("All whitelist interfaces were filtered out") leaves
# the participant deaf for its whole life, even after the link comes up. A robot booting before
# its Wi-Fi, or a veth whose peer is not up yet, would run a node that never hears anyone.

_IFF_UP, _IFF_RUNNING = 0x1, 0x40
_SIOCGIFFLAGS, _SIOCGIFADDR = 0x8913, 0x8915


def allowed_addresses(profile: Path) -> list[str]:
    """The addresses of the ``interfaceWhiteList`` entries of a Fast DDS profile (empty: every
    interface is allowed, or the file cannot be read; Fast DDS itself reports a broken file)."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(profile).getroot()
    except (OSError, ET.ParseError):
        return []
    def named(element: ET.Element, tag: str) -> bool:
        return element.tag.rsplit("}", 1)[-1] == tag  # with or without the profiles' namespace

    found = [entry.text.strip() for allowed in root.iter() if named(allowed, "interfaceWhiteList")
             for entry in allowed if named(entry, "address") and entry.text]
    return list(dict.fromkeys(found))


def interface_states() -> dict[str, tuple[str, bool]]:
    """Each local IPv4 address (the primary one of each interface) -> (interface, whether it is up
    with a carrier: IFF_UP and IFF_RUNNING, what Fast DDS requires). Empty where the ioctls do not
    exist (not Linux)."""
    try:
        import fcntl
        import struct
    except ImportError:
        return {}
    states: dict[str, tuple[str, bool]] = {}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        for _, name in socket.if_nameindex():
            request = struct.pack("16s16x", name.encode()[:15])
            try:
                flags = struct.unpack_from("16xH", fcntl.ioctl(probe, _SIOCGIFFLAGS, request))[0]
                address = socket.inet_ntoa(fcntl.ioctl(probe, _SIOCGIFADDR, request)[20:24])
            except OSError:  # no IPv4 address on it
                continue
            states[address] = (name, bool(flags & _IFF_UP) and bool(flags & _IFF_RUNNING))
    return states


def _is_local(address: str) -> bool:
    """Whether some interface has ``address`` (also a secondary one, which the ioctls miss)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind((address, 0))
        except OSError:
            return False
    return True


def interfaces_down(addresses: list[str]) -> list[str]:
    """Why each of ``addresses`` cannot carry DDS yet, e.g. ``'10.0.0.2 (wlan0: down or no
    carrier)'``; empty when all can."""
    states = interface_states()
    down = []
    for address in addresses:
        if address in states:
            name, running = states[address]
            if not running:
                down.append(f"{address} ({name}: down or no carrier)")
        elif not _is_local(address):
            down.append(f"{address} (no interface has this address)")
    return down


def await_interfaces(profile: Path, wait_s: float = INTERFACE_WAIT_S,
                     say: Callable[[str], None] | None = None) -> None:
    """Return once every interface ``profile`` allows is up; wait up to ``wait_s`` for them (one
    line on stderr while waiting). Raise :class:`DdsConfigError` if none came up: a participant
    created now would hear nothing. If only some did, say so and go on with those."""
    addresses = allowed_addresses(profile)
    down = interfaces_down(addresses)
    if not down:
        return
    say = say or (lambda line: print(line, file=sys.stderr, flush=True))
    say(f"swarm: waiting up to {wait_s:g} s for {', '.join(down)}: the DDS profile "
        f"({profile.name}) allows only {', '.join(addresses)}")
    deadline = time.monotonic() + wait_s
    while down and time.monotonic() < deadline:
        time.sleep(0.1)
        down = interfaces_down(addresses)
    if not down:
        return
    if len(down) == len(addresses):
        raise DdsConfigError(f"{', '.join(down)} after {wait_s:g} s: DDS would hear nothing "
                             f"(the profile {profile} allows only {', '.join(addresses)})")
    say(f"swarm: going on without {', '.join(down)}: DDS will not use it in this process")


def _apply(env: MutableMapping[str, str], domain_id: int | None) -> None:
    _refuse_security(env)
    user_profile = env.get(USER_PROFILE_VARIABLE, "")
    if user_profile:
        if not Path(user_profile).is_file():
            raise DdsConfigError(f"{USER_PROFILE_VARIABLE}={user_profile}: no such file")
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = user_profile
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    else:
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(LOOPBACK_PROFILE)
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("FASTDDS_DEFAULT_PROFILES_FILE", None)
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if domain_id is not None:
        if not 0 <= domain_id <= MAX_DOMAIN_ID:
            raise DdsConfigError(f"ROS_DOMAIN_ID must be in 0..{MAX_DOMAIN_ID}, got {domain_id}")
        env["ROS_DOMAIN_ID"] = str(domain_id)


def _refuse_security(env: Mapping[str, str]) -> None:
    asked = [f"{SECURITY_VARIABLE}={env[SECURITY_VARIABLE]}"] if env.get(SECURITY_VARIABLE) else []
    if env.get("ROS_SECURITY_ENABLE") == "true":  # rcl's own test: exactly "true"
        asked.append("ROS_SECURITY_ENABLE=true")
    if asked:
        raise DdsConfigError(f"{', '.join(asked)}: DDS-Security is not available: the Fast DDS and "
                             "rmw_fastrtps of the PyPI Jazzy wheels are built without it "
                             "(HAVE_SECURITY 0); see docs/security.md")


# Test blocks stay in 1..101. A domain's RTPS ports are 7400 + 250 d and up: from domain 102 to
# 214 they fall in Linux's ephemeral range (32768-60999), where any process's outgoing socket can
# hold one (ROS 2's own advice: domains 0-101 and 215-232). The benchmarks use 215-230.
TEST_DOMAIN_LIMIT = 101


def test_domains(pid: int, size: int = 10) -> range:
    """A block of ``size`` domain ids for one test process (``pid``), within 1..TEST_DOMAIN_LIMIT
    (the benchmarks' fixed domains, 215-230, stay clear of tests): two test runs on one machine
    get different blocks unless their pids collide modulo the number of blocks.

    The workers of one pytest-xdist run (``PYTEST_XDIST_WORKER`` = ``gw<i>``) take consecutive
    blocks from one start drawn from the run's id, so that they never share a block."""
    blocks = max(TEST_DOMAIN_LIMIT // size, 1)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    run_id = os.environ.get("PYTEST_XDIST_TESTRUNUID", "")
    if worker.startswith("gw") and worker[2:].isdigit() and run_id:
        start = int(hashlib.sha256(run_id.encode()).hexdigest()[:8], 16)
        index = (start + int(worker[2:])) % blocks
    else:
        index = pid % blocks
    first = 1 + size * index
    return range(first, first + size)


def peers_profile(interface: str, peers: list[str], shared_memory: bool = True) -> str:
    """A Fast DDS profile for one host of a swarm spread over several machines: UDP on
    ``interface`` only (the address of the swarm's network on this host), unicast discovery with
    the other hosts' addresses as initial peers (no multicast needed), and shared memory between
    the processes of this host unless ``shared_memory`` is False. Save it and point
    ``SWARM_DDS_PROFILE`` at it on that host (docs/multi_host.md)."""
    import ipaddress

    for address in [interface, *peers]:
        try:
            ipaddress.IPv4Address(address)
        except ValueError:
            raise DdsConfigError(f"not an IPv4 address: {address!r}") from None
    locator = "<locator><udpv4><address>{}</address></udpv4></locator>"
    # this host's own address too: its other processes are peers as well
    peer_list = "".join(locator.format(a) for a in dict.fromkeys([interface, *peers]))
    transports = ["udp_swarm"] + (["shm"] if shared_memory else [])
    shm = ("    <transport_descriptor><transport_id>shm</transport_id><type>SHM</type>"
           "</transport_descriptor>\n") if shared_memory else ""
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- generated by swarm_ros.dds.peers_profile: UDP on {interface}, peers {', '.join(peers)} -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_swarm</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>{interface}</address></interfaceWhiteList>
      <maxInitialPeersRange>{MAX_PROCESSES_PER_HOST}</maxInitialPeersRange>
      <sendBufferSize>{SOCKET_BUFFER_BYTES}</sendBufferSize>
      <receiveBufferSize>{SOCKET_BUFFER_BYTES}</receiveBufferSize>
    </transport_descriptor>
{shm}  </transport_descriptors>
  <participant profile_name="swarm_host" is_default_profile="true">
    <rtps>
      <useBuiltinTransports>false</useBuiltinTransports>
      <userTransports>{''.join(f'<transport_id>{t}</transport_id>' for t in transports)}</userTransports>
      <builtin>
        <metatrafficUnicastLocatorList>{locator.format(interface)}</metatrafficUnicastLocatorList>
        <initialPeersList>{peer_list}</initialPeersList>
      </builtin>
      <defaultUnicastLocatorList>{locator.format(interface)}</defaultUnicastLocatorList>
    </rtps>
  </participant>
</profiles>
"""
