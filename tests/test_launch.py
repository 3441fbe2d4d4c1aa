"""Issue 19 item 3: the launch file starts what ``swarm run`` plans, and nothing written twice.

``launch`` and ``launch_ros`` have no PyPI wheels: the launch file is run here with stand-ins for
them that record the actions it creates, and those are compared with the plan; the clock and
recorder processes it adds are run for real beside the node entry points, as ``ros2 launch``
would start them. tests/test_ros_ws.py checks that colcon installs the launch file;
tests/test_launch_real.py runs it under the real (vendored) launch and launch_ros.
"""
from __future__ import annotations

import ast
import json
import os
import re
import runpy
import signal
import subprocess
import sys
import types
from pathlib import Path
from typing import Any

import pytest
import yaml
from conftest import REPO

from bringup_scripts.bringup import launch, plan, topology_file
from bringup_scripts.bringup.options import TOPOLOGY_COPY
from swarm_ros import dds

LAUNCH_FILE = REPO / "ros_ws" / "src" / "bringup_scripts" / "launch" / "swarm.launch.py"
SHIPPED = sorted(p.name for p in topology_file.SHIPPED.glob("*.yaml"))


def _expected_nodes(name: str, robots: set[str] | None = None) -> list[launch.LaunchEntity]:
    """The plan's nodes, as the launch should start them."""
    return [launch.LaunchEntity(n.kind, n.robot, *launch.EXECUTABLES[n.kind], n.parameters,
                                n.remaps)
            for n in plan.plan_nodes(topology_file.load(name), robots)]


def _process_args(entity: launch.LaunchEntity) -> Any:
    """The process entity's command line, parsed as its module parses it."""
    assert entity.command[:3] == (sys.executable, "-m", launch.MODULE), entity.command
    seen: dict[str, Any] = {}
    saved = launch.run
    launch.run = lambda args: seen.setdefault("args", args) and 0  # type: ignore[assignment]
    try:
        launch.main(list(entity.command[3:]))
    finally:
        launch.run = saved
    return seen["args"]


@pytest.mark.parametrize("name", SHIPPED)
def test_what_the_launch_starts_is_the_plan_and_its_clock_and_recorder(name: str) -> None:
    bringup, *nodes = launch.launch_entities(name)
    assert nodes == _expected_nodes(name)
    assert all(dict(n.parameters)["use_sim_time"] is True for n in nodes)
    assert (bringup.name, bringup.ends_launch) == ("swarm_bringup", True)  # the run's end
    args = _process_args(bringup)
    assert (args.topology, args.speed, args.robots, args.duration, args.clock, args.out) == (
        str(topology_file.resolve(name).resolve()), 1.0, "", None, True,
        str(Path("runs").resolve()))


def test_the_launch_arguments_choose_robots_clock_recorder_and_pace() -> None:
    bringup, *nodes = launch.launch_entities("triangle.yaml", robots="leader,f1", duration="12",
                                             speed="2", record="false")
    assert nodes == _expected_nodes("triangle.yaml", {"leader", "f1"})
    args = _process_args(bringup)
    assert (args.robots, args.speed, args.duration, args.clock, args.out) == (
        "leader,f1", 2.0, 12.0, True, None)
    bringup, *nodes = launch.launch_entities("leader.yaml", clock="False")
    args = _process_args(bringup)
    assert (args.clock, bringup.ends_launch) == (False, False)  # records until the launch ends
    assert launch.launch_entities("leader.yaml", clock="false", record="false") == \
        _expected_nodes("leader.yaml")
    with pytest.raises(ValueError, match="record:=maybe: expected true or false"):
        launch.launch_entities("leader.yaml", record="maybe")


def test_every_executable_is_an_entry_point_of_its_package() -> None:
    """``ros2 run PACKAGE EXECUTABLE`` finds each: a console script of the package's setup.py,
    whose function exists."""
    import importlib

    assert set(launch.EXECUTABLES) == {n.kind for name in SHIPPED
                                       for n in plan.plan_nodes(topology_file.load(name))}
    for package, executable in launch.EXECUTABLES.values():
        setup = (REPO / "ros_ws" / "src" / package / "setup.py").read_text()
        found = re.search(rf'"{executable} = ([\w.]+):(\w+)"', setup)
        assert found, f"{package}/setup.py has no console script {executable}"
        module, function = found.groups()
        assert callable(getattr(importlib.import_module(module), function))


def _imported_at_module_level(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    names = set()
    for node in tree.body:
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_neither_the_launch_file_nor_its_module_imports_launch_until_launch_time() -> None:
    compile(LAUNCH_FILE.read_text(), str(LAUNCH_FILE), "exec")
    for path in (LAUNCH_FILE, Path(launch.__file__)):
        assert not _imported_at_module_level(path) & {"launch", "launch_ros", "rclpy"}, path
    out = subprocess.run([sys.executable, "-c", "import runpy, sys; runpy.run_path(sys.argv[1]); "
                          "print(sorted(m for m in ('launch', 'launch_ros', 'rclpy') "
                          "if m in sys.modules))", str(LAUNCH_FILE)],
                         capture_output=True, text=True, timeout=60, cwd=REPO)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stderr


class _Recorded:
    """A stand-in launch class: keeps its arguments, and itself in ``made``."""

    made: list[_Recorded] = []

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args, self.kwargs = args, kwargs
        _Recorded.made.append(self)


def _stand_ins(monkeypatch: pytest.MonkeyPatch) -> dict[str, type]:
    """``launch``, ``launch.actions`` and ``launch_ros.actions`` of stand-in classes."""
    classes = {name: type(name, (_Recorded,), {}) for name in (
        "LaunchDescription", "DeclareLaunchArgument", "OpaqueFunction", "ExecuteProcess",
        "Shutdown", "Node")}
    modules = {"launch": ["LaunchDescription"],
               "launch.actions": ["DeclareLaunchArgument", "OpaqueFunction", "ExecuteProcess",
                                  "Shutdown"],
               "launch_ros": [], "launch_ros.actions": ["Node"]}
    for name, members in modules.items():
        module = types.ModuleType(name)
        for member in members:
            setattr(module, member, classes[member])
        monkeypatch.setitem(sys.modules, name, module)
    sys.modules["launch"].actions = sys.modules["launch.actions"]  # type: ignore[attr-defined]
    sys.modules["launch_ros"].actions = sys.modules["launch_ros.actions"]  # type: ignore[attr-defined]
    _Recorded.made = []
    return classes


def test_with_stand_in_launch_modules_the_launch_file_starts_the_plan(
        monkeypatch: pytest.MonkeyPatch) -> None:
    classes = _stand_ins(monkeypatch)
    description = runpy.run_path(str(LAUNCH_FILE))["generate_launch_description"]()
    assert isinstance(description, classes["LaunchDescription"])
    (entries,) = description.args
    declared = [e for e in entries if isinstance(e, classes["DeclareLaunchArgument"])]
    assert [d.args[0] for d in declared] == [name for name, _, _ in launch.ARGUMENTS]
    assert "default_value" not in declared[0].kwargs  # topology:= is required
    defaults = {d.args[0]: d.kwargs["default_value"] for d in declared[1:]}
    (opaque,) = [e for e in entries if isinstance(e, classes["OpaqueFunction"])]
    _Recorded.made = []
    context = types.SimpleNamespace(launch_configurations={**defaults, "topology": "crossing.yaml"})
    actions = opaque.kwargs["function"](context)
    nodes = [a for a in actions if isinstance(a, classes["Node"])]
    processes = [a for a in actions if isinstance(a, classes["ExecuteProcess"])]
    assert len(nodes) + len(processes) == len(actions)
    entities = launch.launch_entities("crossing.yaml")
    assert [{k: a.kwargs[k] for k in ("package", "executable", "namespace", "name", "parameters",
                                      "remappings")} for a in nodes] == [
        {"package": e.package, "executable": e.executable, "namespace": e.namespace,
         "name": e.name, "parameters": [dict(e.parameters)], "remappings": list(e.remappings)}
        for e in entities if e.executable]
    assert any(a.kwargs["remappings"] for a in nodes)  # crossing.yaml's safety filters
    assert [(a.kwargs["name"], a.kwargs["cmd"]) for a in processes] == [
        (e.name, list(e.command)) for e in entities if not e.executable]
    (bringup,) = processes
    assert [type(x).__name__ for x in bringup.kwargs["on_exit"]] == ["Shutdown"]


# -- the launch's processes, for real -----------------------------------------------------------


def _as_launch_ros_starts(entity: launch.LaunchEntity, params_dir: Path) -> list[str]:
    """A node's command line as launch_ros builds it: the executable, its name and namespace,
    its parameters in a params file, its remappings. The venv's console scripts stand for the
    install's lib/<package>/<executable> (tests/test_ros_ws.py starts those)."""
    params = params_dir / f"{entity.namespace}_{entity.name}.yaml"
    params.write_text(yaml.safe_dump({"/**": {"ros__parameters": dict(entity.parameters)}}))
    args = [str(Path(sys.prefix) / "bin" / entity.executable), "--ros-args",
            "-r", f"__node:={entity.name}", "-r", f"__ns:=/{entity.namespace}",
            "--params-file", str(params)]
    for source, target in entity.remappings:
        args += ["-r", f"{source}:={target}"]
    return args


@pytest.mark.graph
def test_launched_processes_run_the_swarm_on_their_clock_and_record_it(
        tmp_path: Path, domain_id: int) -> None:
    """leader.yaml as the launch starts it: one process per node, the clock, the recorder. The
    clock starts once the nodes hear it (the plant's odometry begins at t = 0), ends the run at
    its duration; the recorder's bag says how the leader did and holds its /diagnostics."""
    duration = 3
    entities = launch.launch_entities("leader.yaml", duration=str(duration), out=str(tmp_path))
    env = dds.environment(domain_id)
    env["PYTHONFAULTHANDLER"] = "1"
    procs: dict[str, subprocess.Popen[str]] = {}
    try:
        for e in entities:
            command = list(e.command) if e.command else _as_launch_ros_starts(e, tmp_path)
            procs[e.name if e.command else f"/{e.namespace}/{e.name}"] = subprocess.Popen(
                command, env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                text=True)
        procs["swarm_bringup"].wait(timeout=120)  # the launch's Shutdown comes at its exit
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        outputs = {}
        for name, proc in procs.items():
            try:
                outputs[name] = proc.communicate(timeout=30)[0]
            except subprocess.TimeoutExpired:
                proc.kill()
                outputs[name] = proc.communicate()[0]
    assert all(p.returncode == 0 for p in procs.values()), {
        n: (p.returncode, outputs[n][-1500:]) for n, p in procs.items()}
    assert "warning" not in outputs["swarm_bringup"], outputs["swarm_bringup"]  # all came in time
    (bag,) = [p for p in tmp_path.iterdir() if p.is_dir() and p.name.startswith("leader_")]
    assert (bag / TOPOLOGY_COPY).read_bytes() == topology_file.resolve("leader.yaml").read_bytes()
    report = subprocess.run([sys.executable, "-m", "bringup_scripts.cli", "report", str(bag),
                             "--json"], capture_output=True, text=True, timeout=120, cwd=REPO,
                            env={k: v for k, v in os.environ.items()})
    assert report.returncode == 0, report.stderr
    metrics = json.loads(report.stdout)
    from bringup_scripts.bags.reader import read_messages
    from bringup_scripts.report.metrics import load_series

    odom = load_series(bag)["/leader/odom"]
    assert odom[0, 0] == 0.0 and odom[-1, 0] == pytest.approx(duration)
    assert len(odom) == duration * 50 + 1  # every tick heard, none lost at the start
    assert metrics["leader_rmse_m"] < 0.1, (bag, metrics["leader_rmse_m"])
    arrays = [m.message for m in read_messages(bag, ["/diagnostics"])]
    assert [a.header.stamp.sec for a in arrays] == list(range(1, duration + 1))
    assert all(s.hardware_id == "leader" and s.level == 0 for a in arrays for s in a.status)
