"""Issue 25 item 7: ``swarm.launch.py`` under the real Jazzy ``launch`` and ``launch_ros``.

Neither has a PyPI wheel: their Jazzy sources are vendored in tests/vendor (commits in the
READMEs there), and tests/tools/ros2_launch.py runs a launch file as ``ros2 launch`` does, through
``launch.LaunchService``. ``launch_ros``'s ``Node`` finds its executable through the ament index
(``get_package_prefix``), which the wheels do not fill for our packages: :func:`install_prefix`
lays out what ``colcon build`` installs for them (tests/test_ros_ws.py checks colcon's own
install): the index markers, each ``package.xml``, the launch file in
``share/bringup_scripts/launch``, and in ``lib/<package>/`` a script per console script of
``ros_ws/src/<package>/setup.py`` on the venv's Python. docs/launch.md, "Under the real launch".
"""
from __future__ import annotations

import configparser
import json
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from conftest import REPO, swarm

from bringup_scripts.bringup import launch, topology_file
from bringup_scripts.testing import next_domain
from swarm_ros import dds

WS_SRC = REPO / "ros_ws" / "src"
ROS2_LAUNCH = REPO / "tests" / "tools" / "ros2_launch.py"
DURATION_S = 8  # simulated seconds of each run: each topology runs twice in real time


def _console_scripts(setup_py: Path) -> dict[str, tuple[str, str]]:
    """``name = module:function`` of a package's setup.py console_scripts."""
    return {name: (module, function) for name, module, function in
            re.findall(r'"(\w+) = ([\w.]+):(\w+)"', setup_py.read_text())}


def install_prefix(root: Path) -> Path:
    """One install prefix, as ``colcon build --merge-install`` makes it, of every ament_python
    package of ros_ws/src (what ``ament_setup.setup_package`` installs as data files, and its
    console scripts where its setup.cfg puts them), running the venv's code."""
    for setup_py in sorted(WS_SRC.glob("*/setup.py")):
        src, name = setup_py.parent, setup_py.parent.name
        index = root / "share" / "ament_index" / "resource_index" / "packages"
        index.mkdir(parents=True, exist_ok=True)
        shutil.copy(src / "resource" / name, index / name)
        (root / "share" / name).mkdir(parents=True)
        shutil.copy(src / "package.xml", root / "share" / name / "package.xml")
        if (src / "launch").is_dir():
            shutil.copytree(src / "launch", root / "share" / name / "launch")
        config = configparser.ConfigParser()
        config.read(src / "setup.cfg")
        scripts = config.get("install", "install_scripts", fallback="$base/bin")
        bin_dir = root / scripts.replace("$base/", "")
        bin_dir.mkdir(parents=True, exist_ok=True)
        for script, (module, function) in _console_scripts(setup_py).items():
            path = bin_dir / script
            path.write_text(f"#!{sys.executable}\nimport sys\nfrom {module} import {function}\n"
                            f"if __name__ == '__main__':\n    sys.exit({function}())\n")
            path.chmod(0o755)
    return root


@pytest.fixture(scope="module")
def prefix(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return install_prefix(tmp_path_factory.mktemp("install"))


def _environment(prefix: Path, base: dict[str, str], home: Path) -> dict[str, str]:
    """A shell with the install sourced over the underlay (the venv): ``AMENT_PREFIX_PATH``, and
    ``ROS_HOME`` for the launch's and the nodes' logs."""
    env = dict(base)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(
        [str(prefix), *[p for p in env.get("AMENT_PREFIX_PATH", sys.prefix).split(os.pathsep) if p]])
    env["ROS_HOME"] = str(home)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def test_the_prefix_holds_what_launch_ros_looks_up(prefix: Path) -> None:
    """Every executable of the launch, where ``ExecutableInPackage`` looks (``lib/<package>``)."""
    for package, executable in launch.EXECUTABLES.values():
        path = prefix / "lib" / package / executable
        assert os.access(path, os.X_OK), path
        assert (prefix / "share/ament_index/resource_index/packages" / package).is_file()
    assert (prefix / "share/bringup_scripts/launch/swarm.launch.py").read_bytes() == \
        (WS_SRC / "bringup_scripts/launch/swarm.launch.py").read_bytes()


def test_the_real_launch_reads_the_arguments_of_the_launch_file(prefix: Path, tmp_path: Path) -> None:
    """``ros2 launch bringup_scripts swarm.launch.py --show-args``, as ros2launch prints them."""
    env = _environment(prefix, dict(os.environ), tmp_path)
    out = subprocess.run([sys.executable, str(ROS2_LAUNCH), "--show-args", "bringup_scripts",
                          "swarm.launch.py"], capture_output=True, text=True, timeout=60, env=env,
                         cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    shown = re.findall(r"^    '(\w+)':\n        (.*)\n(?:        \(default: '(.*)'\))?", out.stdout,
                       re.MULTILINE)
    assert [(n, d) for n, d, _ in shown] == [(n, d) for n, _, d in launch.ARGUMENTS], out.stdout
    assert [default if default is not None else None for _, default, _ in launch.ARGUMENTS] == \
        [None, *[s[2] for s in shown[1:]]], out.stdout


# -- the launch, for real, against swarm run -------------------------------------------------

# `swarm report --json` metrics held equal between the launch and `swarm run` of the same
# topology and duration, both in real time: (dotted path, "*" = every follower, absolute
# tolerance). swarm run's real-time metrics are the same run after run (a clock hub in each of
# its processes); a launched swarm's are not: each node hears /clock by itself, and on a loaded
# machine a node now and then acts on an input a tick old. Tolerances: about twice the largest
# difference of 11 launches of triangle.yaml at load average 5-13 on 2 cores (docs/launch.md,
# "Under the real launch"); in make test-realtime, as more load could take a launched swarm past
# them (make test holds what does not hang on the load). Not compared at all, as they hang on
# when each message came: the observer's speed and rate errors (2-18x swarm run's) and the
# instants a metric first stays within its band (slip within 2 %: from 2.5-7.5 s, not 0.4-1.7 s).
COMPARED: tuple[tuple[str, float], ...] = (
    ("leader_rmse_m", 0.02),  # largest seen: 0.0012 m (leader.yaml), 0.0091 m (triangle)
    ("leader_max_error_m", 0.12),  # 0.059 m (a stale input at t = 0.5 s, while slip adapts)
    ("slip_estimate.leader.left", 0.03),  # the 2 % band; largest seen: 0.0027
    ("slip_estimate.leader.right", 0.03),
    ("formation_rmse_m", 0.03),  # 0.014 m
    ("follower_rmse_m.*", 0.04),  # 0.020 m
    ("total_formation_error.mean", 0.06),  # 0.029
    ("total_formation_error.final", 0.02),  # 0.007
    ("slip_estimate.*.left", 0.03),  # 0.0022
    ("slip_estimate.*.right", 0.03),
    ("observer_error.*.position_m_rms_after_2s", 0.003),  # 0.0010 m
)


def _metric(metrics: dict[str, Any], path: str) -> list[tuple[str, Any]]:
    """(path, value) of each metric ``path`` names in a report; "*": each follower."""
    found = [("", metrics)]
    for key in path.split("."):
        found = [(f"{where}.{k}".lstrip("."), value[k]) for where, value in found
                 for k in (metrics.get("followers", []) if key == "*" else [key])]
    return found


def _report(bag: Path) -> dict[str, Any]:
    """What ``swarm report BAG --json`` prints (its ``compute``, in this process)."""
    from bringup_scripts.report.metrics import compute, to_json

    return json.loads(to_json(compute(bag)))


def _launch(name: str, prefix: Path, out: Path, domain: int) -> tuple[Path, str]:
    """``ros2 launch bringup_scripts swarm.launch.py topology:=NAME`` on the vendored launch:
    its bag and its output (ending with the launch's own exit)."""
    out.mkdir()
    env = _environment(prefix, dds.environment(domain), out / "ros_home")
    proc = subprocess.run([sys.executable, str(ROS2_LAUNCH), "bringup_scripts", "swarm.launch.py",
                           f"topology:={name}", f"duration:={DURATION_S}", f"out:={out / 'bags'}"],
                          capture_output=True, text=True, timeout=240, env=env, cwd=out)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output[-4000:]
    (bag,) = (out / "bags").iterdir()
    return bag, output


@dataclass(frozen=True)
class Runs:
    """One topology launched under the real launch, then run by ``swarm run`` (real time, the
    same duration): the two bags, the launch's output and its wall time."""

    name: str
    launched: Path
    output: str
    launch_s: float
    run_bag: Path


@pytest.fixture(scope="module", params=["leader.yaml", "triangle.yaml"])
def runs(request: pytest.FixtureRequest, prefix: Path,
         tmp_path_factory: pytest.TempPathFactory) -> Runs:
    """Both runs of a topology, once for the tests of this module (DDS: the tests are graph)."""
    name, base = request.param, tmp_path_factory.mktemp(request.param.split(".")[0])
    started = time.monotonic()
    launched, output = _launch(name, prefix, base / "launch", next_domain())
    launch_s = time.monotonic() - started
    ran = swarm("run", name, "--duration", str(DURATION_S), "--out", str(base / "run"),
                "--name", "run", "--quiet", domain=next_domain(), timeout=240)
    assert ran.returncode == 0, ran.stderr[-3000:]
    return Runs(name, launched, output, launch_s, base / "run" / "run")


@pytest.mark.graph  # in make test: nothing here hangs on the machine's load
@pytest.mark.xdist_group("real_launch")  # one worker: the runs fixture made once
def test_the_real_launch_starts_the_swarm_ends_it_and_records_what_swarm_run_records(
        runs: Runs) -> None:
    """The real LaunchService starts every planned node (a ``launch_ros`` Node each, found in
    the install prefix) and the clock and recorder process; the clock waits for them all; that
    process's exit shuts the launch down, and every node ends cleanly on the SIGINT it sends.
    Its bag has the topics (and types) of ``swarm run``'s, every tick of every plant from t = 0,
    and what the parameters set as swarm run's nodes have it (initial poses, true slip)."""
    from bringup_scripts.bags.reader import bag_topics
    from bringup_scripts.report.metrics import load_series

    entities, output = launch.launch_entities(runs.name), runs.output
    assert output.count("process started with pid") == len(entities), output[-4000:]
    assert output.count("process has finished cleanly") == len(entities), output[-4000:]
    assert "sending signal 'SIGTERM'" not in output and "SIGKILL" not in output, output[-4000:]
    assert "swarm: warning" not in output, output[-4000:]  # every node came up before the clock
    assert bag_topics(runs.launched) == bag_topics(runs.run_bag)
    ours, theirs = load_series(runs.launched), load_series(runs.run_bag)
    rate_hz = topology_file.load(runs.name).rate_hz
    for robot in {e.namespace for e in entities if e.executable}:
        odom = ours[f"/{robot}/odom"]
        assert len(odom) == DURATION_S * rate_hz + 1 and odom[0, 0] == 0.0, robot
        assert (odom[0] == theirs[f"/{robot}/odom"][0]).all(), robot  # the initial pose
        assert (ours[f"/{robot}/slip_true"][:, 1:] == theirs[f"/{robot}/slip_true"][:, 1:]).all()


@pytest.mark.realtime  # make test-realtime: how a launched swarm does hangs on the load (COMPARED)
@pytest.mark.graph
@pytest.mark.xdist_group("real_launch")
def test_the_metrics_of_the_real_launch_agree_with_swarm_run(runs: Runs) -> None:
    """``swarm report --json`` of both bags: each metric of :data:`COMPARED` within its
    tolerance."""
    ours, theirs = _report(runs.launched), _report(runs.run_bag)
    assert ours.get("followers") == theirs.get("followers")
    far = [f"{where}: launch {a:.4g}, swarm run {b:.4g} (tolerance {tol:g})"
           for path, tol in COMPARED if path.split(".")[0] in theirs
           for (where, a), (_, b) in zip(_metric(ours, path), _metric(theirs, path), strict=True)
           if not abs(a - b) <= tol]
    assert not far, f"{runs.name} (launch {runs.launch_s:.0f} s wall): " + "; ".join(far)
