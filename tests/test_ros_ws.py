"""The colcon workspace ``ros_ws``: it builds as ament_python packages, and what it installs runs.

colcon (``colcon-common-extensions`` from PyPI, in the venv) builds ``ros_ws/src`` into this
test's tmp dir (build, install and log bases all there, so nothing lands in the repo). The
installed layout is then used as a user would after ``source install/setup.bash`` on top of a
sourced Jazzy: here the venv is that underlay (``AMENT_PREFIX_PATH`` = the venv, its ``bin`` on
``PATH``). The shell is a fresh one: the variables of the test's own Python (``PYTHONPATH``, the
ROS wheels' bootstrap) are dropped, so each entry point has to start from its shebang alone.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from importlib.metadata import version as distribution_version
from pathlib import Path
from xml.etree import ElementTree

import pytest

from swarm_ros import dds

# colcon builds: not in `make test-fast`; one xdist worker takes the module, so each build is made once
pytestmark = [pytest.mark.workspace, pytest.mark.xdist_group("ros_ws_builds")]

REPO = Path(__file__).resolve().parents[1]
WS_SRC = REPO / "ros_ws" / "src"
COLCON = Path(sys.prefix) / "bin" / "colcon"
VENV_BIN = Path(sys.prefix) / "bin"
SITE = f"lib/python{sys.version_info[0]}.{sys.version_info[1]}/site-packages"  # under a package's prefix

LIBRARIES = ("formation_core", "batch_engine", "swarm_ros")
NODE_EXECUTABLES = {  # package -> executables installed in lib/<package>/, as `ros2 run` finds them
    "sim_robot": ("sim_robot",),
    "leader_controller": ("leader_controller", "reference_robot"),
    "observer_node": ("observer_node",),
    "follower_node": ("follower_node",),
    "safety_filter": ("safety_filter",),
}
PACKAGES = (*LIBRARIES, *NODE_EXECUTABLES, "bringup_scripts")
INTERFACES = "swarm_interfaces"  # the stack's messages: ament_cmake + rosidl, not a symlinked source
# Variables of the test's own process that a user's fresh shell would not have.
_NOT_IN_A_FRESH_SHELL = ("PYTHONPATH", "AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "CMAKE_PREFIX_PATH",
                         "LD_LIBRARY_PATH", "_ROS_WHEELS_BOOTSTRAP_COMPLETE", "ROS_DOMAIN_ID")



def _underlay_env(tmp: Path) -> dict[str, str]:
    """A fresh shell with the underlay (the venv, standing for /opt/ros/jazzy) sourced."""
    assert COLCON.is_file(), f"{COLCON}: missing; install the test extra: pip install -e '.[test]'"
    env = {k: v for k, v in os.environ.items() if k not in _NOT_IN_A_FRESH_SHELL}
    env["AMENT_PREFIX_PATH"] = env["CMAKE_PREFIX_PATH"] = sys.prefix
    env["PATH"] = os.pathsep.join([str(VENV_BIN), env.get("PATH", "/usr/bin:/bin")])
    env["COLCON_HOME"] = str(tmp / "colcon_home")  # no user defaults.yaml changes the build
    return env


def _source(setup_bash: Path, env: dict[str, str]) -> dict[str, str]:
    """The environment after ``source install/setup.bash`` in that shell."""
    out = subprocess.run(["bash", "-c", 'source "$1" && env -0', "_", str(setup_bash)], env=env,
                         capture_output=True, check=True, timeout=30)
    return dict(kv.split("=", 1) for kv in out.stdout.decode().split("\0") if "=" in kv)


def _tree(root: Path) -> set[str]:
    """Every path under ``root`` (symlinks not followed)."""
    return {str(Path(d, f).relative_to(root)) for d, dirs, files in os.walk(root) for f in dirs + files}


def _which(name: str, env: dict[str, str]) -> str:
    import shutil

    found = shutil.which(name, path=env["PATH"])
    assert found, f"{name} not on PATH"
    return found


class Workspace:
    def __init__(self, base: Path, *options: str) -> None:
        self.base, self.install = base, base / "install"
        env = _underlay_env(base)
        before = _tree(WS_SRC)
        args = [str(COLCON), "--log-base", str(base / "log"), "build", "--base-paths", str(WS_SRC),
                "--build-base", str(base / "build"), "--install-base", str(self.install)]
        args += options
        self.build = subprocess.run(args, cwd=base, env=env, capture_output=True, text=True, timeout=240)
        assert self.build.returncode == 0, self.build.stdout[-3000:] + self.build.stderr[-3000:]
        assert _tree(WS_SRC) == before, f"colcon wrote into ros_ws/src: {_tree(WS_SRC) - before}"
        self.env = _source(self.install / "setup.bash", env)

    def python(self, code: str) -> str:
        """Run ``code`` with the sourced environment's ``python3`` (the venv's); its stdout."""
        proc = subprocess.run(["python3", "-c", code], env=self.env, cwd=self.base, capture_output=True,
                              text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr[-2000:]
        return proc.stdout


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Workspace:
    """``colcon build`` of ros_ws (copying install), once for this module."""
    return Workspace(tmp_path_factory.mktemp("ros_ws"))


def test_every_package_is_ament_python_and_links_the_top_level_source(tmp_path: Path) -> None:
    proc = subprocess.run([str(COLCON), "--log-base", os.devnull, "list", "--base-paths", str(WS_SRC)],
                          capture_output=True, text=True, timeout=60, cwd=tmp_path,
                          env=_underlay_env(tmp_path))
    assert proc.returncode == 0, proc.stderr
    found = dict(re.findall(r"^(\S+)\t\S+\t\((\S+)\)$", proc.stdout, re.MULTILINE))
    # "python" here would mean catkin_pkg rejected the package.xml and colcon fell back to plain
    # Python: its prefix would then not join AMENT_PREFIX_PATH, so `ros2 run` could not find it.
    assert found == {**{name: "ros.ament_python" for name in PACKAGES},
                     INTERFACES: "ros.ament_cmake"}, proc.stdout
    version = distribution_version("slipswarm")  # pyproject.toml's, as installed in the venv
    for name in (*PACKAGES, INTERFACES):
        manifest = ElementTree.parse(WS_SRC / name / "package.xml").getroot()
        assert manifest.get("format") == "3", name
        assert manifest.findtext("version") == version, f"{name}/package.xml: version != pyproject's"
        if name == INTERFACES:
            continue
        link = WS_SRC / name / name
        assert link.is_symlink() and not os.path.isabs(os.readlink(link)), f"{link}: not a relative link"
        assert link.resolve() == REPO / name, link


def test_build_installs_ament_packages_with_entry_points_on_the_venv_python(workspace: Workspace) -> None:
    for name in PACKAGES:
        prefix = workspace.install / name
        assert (prefix / "share" / name / "package.xml").is_file(), name
        assert (prefix / "share/ament_index/resource_index/packages" / name).is_file(), name
        # colcon-ros adds this hook to ament_python packages only (not to plain Python ones)
        assert (prefix / "share" / name / "hook" / "ament_prefix_path.dsv").is_file(), name
    scripts = [workspace.install / pkg / "lib" / pkg / exe for pkg, exes in NODE_EXECUTABLES.items()
               for exe in exes]
    scripts.append(workspace.install / "bringup_scripts" / "bin" / "swarm")
    for script in scripts:
        assert os.access(script, os.X_OK), f"{script}: not installed"
        shebang = script.read_text().splitlines()[0]
        assert shebang[2:] in (str(VENV_BIN / "python"), str(VENV_BIN / "python3")), (script, shebang)


def test_installed_code_and_data_files_are_found_in_the_install(workspace: Workspace) -> None:
    out = workspace.python(
        "from ament_index_python.packages import get_package_prefix, get_package_share_directory\n"
        "import bringup_scripts.bringup.topology_file as tf, swarm_ros.dds as dds\n"
        "import swarm_ros.params as params\n"
        f"for name in {(*PACKAGES, INTERFACES)!r}:\n"
        "    print(name, get_package_prefix(name), __import__(name).__file__)\n"
        "from swarm_interfaces.msg import LeaderEstimate\n"
        "from rclpy.serialization import serialize_message as s, deserialize_message as d\n"
        "assert d(s(LeaderEstimate(valid=True, x=2.0)), LeaderEstimate).x == 2.0\n"
        "print('nav_msgs', get_package_share_directory('nav_msgs'))\n"
        "print('data', params.DEFAULTS_FILE, dds.LOOPBACK_PROFILE, tf.resolve('triangle.yaml'))\n"
        "print('half_track_m', params.node_defaults(params.SIM_ROBOT)['half_track_m'])\n")
    rows = {line.split()[0]: line.split()[1:] for line in out.splitlines()}
    for name in (*PACKAGES, INTERFACES):  # the messages too: built by colcon (ament_cmake, rosidl)
        prefix, module = rows[name]
        assert Path(prefix) == workspace.install / name
        assert Path(module).is_relative_to(workspace.install / name), f"{name} imported from {module}"
    assert Path(rows["nav_msgs"][0]).is_relative_to(sys.prefix)  # the underlay's messages
    for data in rows["data"]:
        assert Path(data).is_file() and Path(data).is_relative_to(workspace.install), data
    from swarm_ros import params

    assert rows["half_track_m"] == [str(params.node_defaults(params.SIM_ROBOT)["half_track_m"])]
    installed = workspace.install / "sim_robot" / SITE / "sim_robot/node.py"
    assert installed.read_bytes() == (REPO / "sim_robot/node.py").read_bytes()


def test_installed_swarm_checks_a_shipped_topology_and_rejects_a_bad_one(workspace: Workspace) -> None:
    swarm = workspace.install / "bringup_scripts" / "bin" / "swarm"
    assert Path(_which("swarm", workspace.env)) == swarm  # sourcing put the install's swarm first
    ok = subprocess.run(["swarm", "check", "triangle.yaml"], env=workspace.env, cwd=workspace.base,
                        capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stderr
    shipped = workspace.install / "bringup_scripts" / SITE / "bringup_scripts/topologies/triangle.yaml"
    assert ok.stdout.startswith(f"{shipped}: ok"), ok.stdout
    assert "f3     hears f2" in ok.stdout
    bad = subprocess.run(["swarm", "check", "no_such_topology.yaml"], env=workspace.env, cwd=workspace.base,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert len(bad.stderr.strip().splitlines()) == 1 and "no_such_topology.yaml" in bad.stderr, bad.stderr


# run by the install's python3 with stand-ins for launch and launch_ros (no PyPI wheels): the
# actions the installed launch file creates for a topology, one line each
_LAUNCHED = """
import runpy, sys, types
class Made:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs
for name, members in {"launch": ["LaunchDescription"], "launch_ros": [],
                      "launch.actions": ["DeclareLaunchArgument", "OpaqueFunction",
                                         "ExecuteProcess", "Shutdown"],
                      "launch_ros.actions": ["Node"]}.items():
    sys.modules[name] = types.ModuleType(name)
    for member in members:
        setattr(sys.modules[name], member, type(member, (Made,), {}))
description = runpy.run_path(sys.argv[1])["generate_launch_description"]()
declared = {e.args[0]: e.kwargs.get("default_value") for e in description.args[0]
            if type(e).__name__ == "DeclareLaunchArgument"}
opaque = [e for e in description.args[0] if type(e).__name__ == "OpaqueFunction"][0]
context = types.SimpleNamespace(launch_configurations={**declared, "topology": sys.argv[2]})
for action in opaque.kwargs["function"](context):
    print(type(action).__name__, action.kwargs.get("package"), action.kwargs.get("executable"),
          *action.kwargs.get("cmd", ()))
"""


def test_the_launch_file_is_installed_and_starts_installed_executables(workspace: Workspace) -> None:
    """``ros2 launch bringup_scripts swarm.launch.py`` finds it in share/bringup_scripts/launch;
    every node it starts is an installed executable, its own process an installed module."""
    installed = workspace.install / "bringup_scripts" / "share" / "bringup_scripts" / "launch" / \
        "swarm.launch.py"
    assert installed.read_bytes() == (WS_SRC / "bringup_scripts/launch/swarm.launch.py").read_bytes()
    proc = subprocess.run(["python3", "-c", _LAUNCHED, str(installed), "crossing.yaml"],
                          env=workspace.env, cwd=workspace.base, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    actions = [line.split() for line in proc.stdout.splitlines()]
    nodes = [(pkg, exe) for kind, pkg, exe, *_ in actions if kind == "Node"]
    assert {pkg for pkg, _ in nodes} == set(NODE_EXECUTABLES)  # crossing.yaml has safety filters
    for pkg, exe in nodes:
        assert os.access(workspace.install / pkg / "lib" / pkg / exe, os.X_OK), (pkg, exe)
    (process,) = [cmd for kind, _, _, *cmd in actions if kind == "ExecuteProcess"]
    module = process[process.index("-m") + 1]
    found = workspace.python(f"import importlib.util as u; print(u.find_spec({module!r}).origin)")
    assert Path(found.strip()).is_relative_to(workspace.install / "bringup_scripts"), found


@pytest.mark.graph
def test_installed_node_entry_points_start_and_talk_on_simulated_time(workspace: Workspace,
                                                                        domain_id: int) -> None:
    """A leader and one follower from the six node entry points, one process each, as
    ``ros2 run PKG EXE --ros-args -r __ns:=/ROBOT -p ...`` starts them; the test is their clock."""
    import rclpy
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    from swarm_interfaces.msg import LeaderEstimate as LeaderEstimateMsg

    from swarm_ros import convert, qos

    launches = [
        ("sim_robot", "sim_robot", "leader", ["initial_x_m:=1.5"]),
        ("leader_controller", "reference_robot", "leader", ["initial_x_m:=1.5", "initial_theta_rad:=0.0",
                                                            "profile:=constant"]),
        ("leader_controller", "leader_controller", "leader", []),
        ("sim_robot", "sim_robot", "f1", ["initial_x_m:=1.1"]),
        ("observer_node", "observer_node", "f1", ["leader:=leader"]),
        ("follower_node", "follower_node", "f1", []),
    ]
    env = dds.environment(domain_id, base=workspace.env)
    env["PYTHONFAULTHANDLER"] = "1"  # a node that hangs on SIGINT is aborted with its stacks shown
    procs: list[subprocess.Popen[str]] = []
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    executor = SingleThreadedExecutor(context=context)
    probe = rclpy.create_node("ros_ws_probe", context=context)
    executor.add_node(probe)
    heard: dict[str, list] = {}
    outputs = {"/leader/odom": Odometry, "/leader/reference": Odometry, "/leader/cmd_vel": Twist,
               "/f1/odom": Odometry, "/f1/leader_estimate": LeaderEstimateMsg, "/f1/cmd_vel": Twist}
    for topic, kind in outputs.items():
        probe.create_subscription(kind, topic, heard.setdefault(topic, []).append, qos.STATE)
    clock = probe.create_publisher(Clock, "/clock", qos.CLOCK_PUBLISHER)
    try:
        for pkg, exe, robot, params in launches:
            args = [str(workspace.install / pkg / "lib" / pkg / exe), "--ros-args", "-r", f"__ns:=/{robot}",
                    "-p", "use_sim_time:=true"]
            for param in params:
                args += ["-p", param]
            procs.append(subprocess.Popen(args, env=env, cwd=workspace.base, stdout=subprocess.PIPE,
                                          stderr=subprocess.STDOUT, text=True))
        expected = {(exe, f"/{robot}") for _, exe, robot, _ in launches}
        deadline = time.monotonic() + 30
        while not expected <= set(probe.get_node_names_and_namespaces()):
            assert all(p.poll() is None for p in procs), _outputs(procs)
            assert time.monotonic() < deadline, f"on the graph: {probe.get_node_names_and_namespaces()}"
            executor.spin_once(timeout_sec=0.05)
        while clock.get_subscription_count() < 4:  # both plants, the reference and the observer
            assert time.monotonic() < deadline, "the nodes never subscribed to /clock"
            executor.spin_once(timeout_sec=0.05)
        def estimated() -> bool:  # a real estimate (x, y, theta, v, omega), not "none at this tick"
            return any(m.valid for m in heard["/f1/leader_estimate"])

        tick = 0
        while not (all(heard.values()) and estimated()):
            assert time.monotonic() < deadline, (f"silent: {[t for t, m in heard.items() if not m]}, "
                                                 f"estimate: {estimated()}, {tick} ticks")
            tick += 1
            clock.publish(Clock(clock=convert.to_stamp(tick * 20_000_000)))
            end = time.monotonic() + 0.02
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.005)
        assert abs(heard["/leader/odom"][0].pose.pose.position.x - 1.5) < 0.05  # -p reached the node
        assert abs(heard["/f1/odom"][0].pose.pose.position.x - 1.1) < 0.05
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.send_signal(signal.SIGABRT)  # faulthandler prints every thread's stack
                try:
                    p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        executor.shutdown()
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
    assert [p.returncode for p in procs] == [0] * len(procs), _outputs(procs)


def _outputs(procs: list[subprocess.Popen[str]]) -> str:
    texts = []
    for p in procs:
        if p.poll() is not None and p.stdout is not None:
            texts.append(f"{p.args!r} exited {p.returncode}: {p.stdout.read()[-1500:]}")
    return "\n".join(texts)


def test_symlink_install_runs_from_the_linked_source(tmp_path: Path) -> None:
    """``colcon build --symlink-install``: code and data come from the repo through both links.

    Up to sim_robot only, to keep the test short: the other packages are laid out the same way
    (and the messages come from the underlay: the module's workspace builds them)."""
    ws = Workspace(tmp_path, "--symlink-install", "--packages-up-to", "sim_robot",
                   "--packages-skip", INTERFACES)
    out = ws.python("import swarm_ros.params as p, swarm_ros.dds as d, sim_robot.node as n\n"
                    "print(p.DEFAULTS_FILE.resolve(), d.LOOPBACK_PROFILE.resolve(),"
                    " __import__('pathlib').Path(n.__file__).resolve(), len(p.node_defaults(p.SIM_ROBOT)))")
    *paths, count = out.split()
    assert paths == [str(REPO / path) for path in
                     ("swarm_ros/defaults.yaml", "swarm_ros/localhost.xml", "sim_robot/node.py")]
    assert int(count) > 0
    script = ws.install / "sim_robot/lib/sim_robot/sim_robot"
    assert os.access(script, os.X_OK)
    assert script.read_text().splitlines()[0][2:] in (str(VENV_BIN / "python"), str(VENV_BIN / "python3"))
