"""A CLI without traps (issue 19, item 5): no option swallows a positional, ``--version``, one
exit-code scheme, no traceback on a closed pipe, ``--quiet`` silences progress only, ``--json``
wherever figures are printed, and a leader that refuses a parameter change it cannot honour.

Unmarked tests parse in-process, or run ``python -m bringup_scripts.cli`` for a command that
starts no DDS (a closed pipe needs a real process); those that start DDS are marked graph.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

import pytest
import yaml
from conftest import REPO, swarm

from bringup_scripts import cli
from bringup_scripts.bringup import topology_file

BAG = REPO / "bags" / "golden" / "triangle"
TRIANGLE = topology_file.SHIPPED / "triangle.yaml"


def parse(*argv: str) -> argparse.Namespace:
    return cli.build_parser().parse_args(list(argv))


def cli_process(*args: str, stdout: int | None = subprocess.PIPE, timeout: float = 60.0,
                **kwargs) -> subprocess.CompletedProcess:
    """The real command in a fresh interpreter, for commands that start no DDS (this process's
    environment: its test domain), block-buffered as in a shell pipeline."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    return subprocess.run([sys.executable, "-m", "bringup_scripts.cli", *args], cwd=REPO, env=env,
                          stdout=stdout, stderr=subprocess.PIPE, text=True, timeout=timeout,
                          **kwargs)


# -- no option swallows a positional ---------------------------------------------------------


def _leaves(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """Every command's parser, with the words that reach it (``bench scale``, ...)."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
    for sub in subs:
        for name, child in sub.choices.items():
            yield from _leaves(child, (*path, name))


LEAVES = list(_leaves(cli.build_parser()))


def test_every_command_is_walked() -> None:
    names = {" ".join(path) for path, _ in LEAVES}
    assert {"run", "check", "driver-check", "bench scale", "bench lockstep", "bench hops",
            "bench noise", "bench slip-map", "bench fuzz", "bench kill", "replay", "tables"} <= names
    assert len(names) == 22


@pytest.mark.parametrize("path,parser", LEAVES, ids=[" ".join(p) for p, _ in LEAVES])
def test_no_option_of_any_command_takes_an_optional_value(path: tuple[str, ...],
                                                          parser: argparse.ArgumentParser) -> None:
    """argparse's nargs="?" on an option takes the next word, the positional too."""
    optional = [a.option_strings[0] for a in parser._actions
                if a.option_strings and a.nargs == argparse.OPTIONAL]
    assert not optional, f"swarm {' '.join(path)}: {optional} take an optional value"


@pytest.mark.parametrize("path,parser", LEAVES, ids=[" ".join(p) for p, _ in LEAVES])
def test_every_flag_of_every_command_leaves_the_positionals_alone(
        path: tuple[str, ...], parser: argparse.ArgumentParser) -> None:
    positionals = [a for a in parser._actions if not a.option_strings and a.choices is None]
    required = [w for a in parser._actions if a.option_strings and a.required
                for w in (a.option_strings[0], "x")]
    flags = [a.option_strings[0] for a in parser._actions if a.option_strings and a.nargs == 0
             and not isinstance(a, (argparse._HelpAction, argparse._VersionAction))]
    for flag in flags:
        args = parse(*path, *required, flag, *[f"positional{k}" for k in range(len(positionals))])
        got = [getattr(args, a.dest) for a in positionals]
        expected = [[f"positional{k}"] if a.nargs in ("*", "+") else f"positional{k}"
                    for k, a in enumerate(positionals)]  # a list positional: its one word
        assert got == expected, (path, flag, got)


@pytest.mark.parametrize("argv,port", [
    (["--foxglove", "triangle.yaml"], 8765),  # was: "invalid int value: 'triangle.yaml'"
    (["triangle.yaml", "--foxglove"], 8765),
    (["--foxglove-port", "9000", "triangle.yaml"], 9000),
    (["--foxglove=9001", "triangle.yaml"], 9001),  # the former optional value's spellings
    (["--foxglove", "9002", "triangle.yaml"], 9002),
    (["triangle.yaml"], None),
])
def test_foxglove_is_a_flag_and_its_port_an_option(argv: list[str], port: int | None) -> None:
    args = parse("run", *argv)
    assert (args.topology, args.foxglove) == ("triangle.yaml", port)


@pytest.mark.parametrize("command", [("run",), ("bench", "lockstep")])
@pytest.mark.parametrize("argv,priority", [
    (["--realtime", "triangle.yaml"], 10),
    (["--realtime-priority", "7", "triangle.yaml"], 7),
    (["--realtime=8", "triangle.yaml"], 8),
    (["--realtime", "9", "triangle.yaml"], 9),
])
def test_realtime_is_a_flag_and_its_priority_an_option(command: tuple[str, ...], argv: list[str],
                                                       priority: int) -> None:
    args = parse(*command, *argv)
    assert (args.topology, args.realtime) == ("triangle.yaml", priority)


def test_bench_lockstep_keeps_its_default_topology_under_realtime() -> None:
    assert (parse("bench", "lockstep", "--realtime").topology,
            parse("bench", "scale", "--realtime").realtime) == ("triangle.yaml", 10)


def test_a_list_option_before_the_positional_is_said_how_to_end(
        capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        parse("replay", "--topics", "/clock", "some_bag")
    assert stop.value.code == 2
    assert ("--topics takes every word after it: give the positional arguments first, or end "
            "its list with --") in capsys.readouterr().err
    args = parse("replay", "--topics", "/clock", "/leader/odom", "--", "some_bag")
    assert (args.bag, args.topics) == ("some_bag", ["/clock", "/leader/odom"])


def test_the_real_command_reads_the_topology_after_a_bare_flag() -> None:
    """Refused for the robot, after the topology was read (no DDS: the options are checked
    before anything starts)."""
    done = cli_process("run", "--foxglove", "triangle.yaml", "--robots", "nobody")
    assert done.returncode == 2, done.stderr
    assert done.stderr == ("swarm: error: --robots: 'nobody' is not a robot of triangle "
                           "(robots: leader, f1, f2, f3)\n")


# -- --version and the exit codes --------------------------------------------------------------


def test_version_is_the_package_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        cli.main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out == f"swarm {metadata.version('slipswarm')}\n"


def test_help_states_the_exit_codes() -> None:
    text = cli.build_parser().format_help()
    codes = re.findall(r"^  (\d+) ", text.split("exit codes (every command):\n")[1], re.MULTILINE)
    assert codes == ["0", "1", "2", "3", "130"]
    assert (cli.OK, cli.FAILED, cli.USAGE, cli.HANG, cli.INTERRUPTED) == (0, 1, 2, 3, 130)


@pytest.mark.parametrize("argv,fragment", [
    (["run", "triangle.yaml", "--duration", "-3"], "argument --duration: '-3': must be a number > 0"),
    (["run", "triangle.yaml", "--speed", "0"], "argument --speed: '0': must be a number > 0"),
    (["run", "triangle.yaml", "--foxglove-port", "0"], "must be a TCP port"),
    (["run", "triangle.yaml", "--respawn", "-1"], "must be a number >= 0"),
    (["bench", "observer", "--hops", "0"], "must be an integer >= 1"),
])
def test_a_bad_option_is_usage_exit_2(argv: list[str], fragment: str,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        cli.main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err


def test_duration_minus_3_exits_2_from_the_real_command() -> None:
    done = cli_process("run", "triangle.yaml", "--duration", "-3")
    assert done.returncode == 2
    assert done.stderr.splitlines()[-1] == ("swarm run: error: argument --duration: '-3': must be "
                                            "a number > 0")


def _raising(error: BaseException):
    def raise_it(*_args: object, **_kwargs: object) -> None:
        raise error
    return raise_it


def test_each_ending_of_a_run_has_its_code(monkeypatch: pytest.MonkeyPatch,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    from bringup_scripts.bringup import options, supervisor

    cases = [(options.RunOptionError("--robots: no"), 2, "swarm: error: --robots: no"),
             (options.RunError("f1 exited"), 1, "swarm: error: f1 exited"),
             (options.RunInterruptedError("interrupted before the swarm came up"), 130,
              "swarm: interrupted before the swarm came up"),
             (KeyboardInterrupt(), 130, "swarm: interrupted")]
    for error, code, line in cases:
        monkeypatch.setattr(supervisor, "run", _raising(error))
        assert cli.main(["run", "triangle.yaml"]) == code, error
        assert capsys.readouterr().err == line + "\n"


def test_a_failed_run_of_the_tables_is_1_in_one_line(monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    from bringup_scripts.report import tables

    monkeypatch.setattr(tables, "tables", _raising(RuntimeError("triangle_none_fixed: it died")))
    assert cli.main(["tables"]) == 1
    assert capsys.readouterr().err == "swarm: error: triangle_none_fixed: it died\n"


def test_a_shutdown_that_hangs_exits_3(tmp_path: Path) -> None:
    code = ("import sys, time\nfrom pathlib import Path\nfrom bringup_scripts.bringup import "
            "processes\nprocesses.TEARDOWN_TIMEOUT_S = 0.2\n"
            "processes.TeardownWatchdog(Path(sys.argv[1]))\ntime.sleep(30)\n")
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path / "bag")], cwd=REPO,
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == cli.HANG
    assert done.stderr.startswith("swarm: error: shutting down took more than 0.2 s")


# -- a closed pipe ---------------------------------------------------------------------------


CLOSED_PIPE = [
    ["report", str(BAG)], ["report", str(BAG), "--json"], ["info", str(BAG)],
    ["info", str(BAG), "--json"], ["check", "triangle.yaml"], ["check", "triangle.yaml", "--json"],
    ["--help"], ["run", "--help"], ["--version"],
    ["bench", "observer", "--hops", "1", "--rates", "50", "--duration", "2.5", "--json"],
]


@pytest.mark.parametrize("argv", CLOSED_PIPE, ids=" ".join)
def test_a_closed_pipe_is_no_error(argv: list[str]) -> None:
    """``swarm report BAG | head -1``: the reader has gone before we write."""
    read, write = os.pipe()
    os.close(read)
    try:
        done = cli_process(*argv, stdout=write)
    finally:
        os.close(write)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""  # no traceback, no "Exception ignored ... BrokenPipeError"


def test_tables_into_a_closed_pipe(tmp_path: Path) -> None:
    read, write = os.pipe()
    os.close(read)
    try:
        done = cli_process("tables", "--fast", "--engine", "numpy", "--duration", "1", "--out",
                           str(tmp_path), "--quiet", stdout=write)
    finally:
        os.close(write)
    assert (done.returncode, done.stderr) == (0, "")


def test_an_error_into_a_closed_pipe_keeps_its_code() -> None:
    read, write = os.pipe()
    os.close(read)
    try:
        done = cli_process("report", "/no/such/bag", stdout=write)
    finally:
        os.close(write)
    assert (done.returncode, done.stderr) == (2, "swarm: error: /no/such/bag: no such bag directory\n")


# -- --json on every command that prints figures -------------------------------------------


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]):
    assert cli.main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_check_json(capsys: pytest.CaptureFixture[str]) -> None:
    data = _json(capsys, ["check", "triangle.yaml", "--json"])
    assert (data["name"], data["leader"]["name"], data["rate_hz"]) == ("triangle", "leader", 50.0)
    assert [(f["name"], f["hears"], f["pinned"], f["hops"]) for f in data["followers"]] == [
        ("f1", ["f3"], True, 1), ("f2", ["f1"], False, 2), ("f3", ["f2"], False, 3)]
    assert data["edges"] == [["leader", "f1"], ["f1", "f2"], ["f2", "f3"], ["f3", "f1"]]
    assert data["undirected"] is False and data["positive_definite"] is None
    assert len(data["eigenvalues_real"]) == 3 and min(data["eigenvalues_real"]) > 0


def test_check_of_a_leader_alone(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["check", "leader.yaml"]) == 0  # was a traceback: no H to take eigenvalues of
    assert "0 followers" in capsys.readouterr().out
    data = _json(capsys, ["check", "leader.yaml", "--json"])
    assert (data["followers"], data["eigenvalues_real"]) == ([], [])


def test_tables_json_is_the_file_with_null_for_no_figure(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    data = _json(capsys, ["tables", "--fast", "--engine", "numpy", "--duration", "1", "--out",
                          str(tmp_path), "--json", "--quiet"])
    assert set(data) == {f"{lv}/{md}" for lv in ("none", "mild", "moderate", "severe")
                         for md in ("fixed", "adaptive")}
    assert set(data["mild/adaptive"]) == {"leader_rmse_m", "formation_rmse_m",
                                          "formation_rmse_after_10s_m"}
    assert data["mild/adaptive"]["formation_rmse_after_10s_m"] is None  # a 1 s run has no "after 10 s"
    assert data["mild/fixed"]["leader_rmse_m"] > data["mild/adaptive"]["leader_rmse_m"] > 0


def test_bench_observer_json(capsys: pytest.CaptureFixture[str]) -> None:
    data = _json(capsys, ["bench", "observer", "--hops", "2", "--rates", "50", "--duration", "2.5",
                          "--json"])
    assert (data["hops"], data["duration_s"]) == (2, 2.5)
    assert [(r["rate_hz"], r["observer"]) for r in data["rows"]] == [
        (50.0, "paper"), (50.0, "delay_aware"), (50.0, "ordered")]
    assert [h["hop"] for h in data["rows"][0]["hops"]] == [1, 2]
    assert all(h["position_m"] >= 0 for r in data["rows"] for h in r["hops"])


def test_bench_batch_json() -> None:
    done = cli_process("bench", "batch", "--smoke", "--engine", "numpy", "--runs", "2", "--json")
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    assert [(r["engine"], r["runs"]) for r in data["rows"]] == [("numpy", 2)]
    assert data["rows"][0]["robot_steps"] == 2 * 4 * 25  # runs x robots x periods of 0.5 s
    assert data["threads"] == {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                               "MKL_NUM_THREADS": "1"}
    assert data["met"] is (data["best_per_s_cpu"] >= data["target_per_s_cpu"])


def test_every_command_that_prints_figures_has_json() -> None:
    with_json = {" ".join(path) for path, parser in LEAVES
                 if any("--json" in a.option_strings for a in parser._actions)}
    assert with_json >= {"run", "check", "tables", "report", "info", "bench observer",
                         "bench batch", "bench lockstep", "bench scale", "bench recorder"}


# -- --quiet silences progress only --------------------------------------------------------------


def test_a_drivers_warning_is_said_under_quiet(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    from nav_msgs.msg import Odometry

    from bringup_scripts.bringup import supervisor
    from bringup_scripts.bringup.options import RunOptions

    data = yaml.safe_load(TRIANGLE.read_text())
    data["robots"][2].update({"driver": "external", "topics": {"odom": "driver/odom"}})
    path = tmp_path / "driven.yaml"
    path.write_text(yaml.safe_dump(data))
    run = supervisor._Supervisor(topology_file.load(path), path, 1.0, RunOptions(quiet=True))
    odom = Odometry()
    odom.header.frame_id = "map"
    run.drivers.heard("/f2/driver/odom", odom)
    assert capsys.readouterr().err.startswith(
        "swarm: warning: robot f2: /f2/driver/odom has frame_id 'map', the swarm's world frame")


@pytest.mark.graph
def test_quiet_run_still_says_its_warnings(tmp_path: Path, domain_id: int) -> None:
    run = swarm("run", "triangle.yaml", "--robots", "leader", "--lockstep", "--duration", "1",
                "--peers-timeout", "0.5", "--quiet", "--out", str(tmp_path), "--name", "alone",
                domain=domain_id, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stderr.splitlines() == [
        "swarm: no bringup announced f1, f2, f3 as ready within 0.5 s: starting the clock "
        "without them, and not waiting for their answers"]
    assert "leader leader: tracking RMSE" in run.stdout


@pytest.mark.graph
def test_ctrl_c_before_the_swarm_came_up_is_130(tmp_path: Path, domain_id: int) -> None:
    from swarm_ros import dds

    proc = subprocess.Popen([sys.executable, "-m", "bringup_scripts.cli", "run", "triangle.yaml",
                             "--out", str(tmp_path)], cwd=REPO, env=dds.environment(domain_id),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        first = proc.stderr.readline()  # said once the hosts are started, before they are READY
        assert "recording to" in first, first
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    except BaseException:  # a failed check or a run that does not stop: end it, then say so
        proc.kill()
        proc.communicate()
        raise
    assert proc.returncode == 130, err
    assert err.splitlines()[-1] == "swarm: interrupted before the swarm came up"
    assert out == "" and "Traceback" not in err


# -- a parameter the leader cannot honour at runtime is refused --------------------------------


def _another(value: object) -> object:
    if isinstance(value, bool):
        return not value
    if isinstance(value, float):
        return value + 1.0
    if isinstance(value, str):
        return value + "_other"
    if isinstance(value, list):  # the slip map's bounds (doubles) and neighbours (strings)
        return [*value, 1.0] if value and isinstance(value[0], float) else [*value, "other"]
    raise AssertionError(f"a parameter of type {type(value)}")


@pytest.mark.graph
def test_the_leader_refuses_every_parameter_change_with_its_reason(domain_id: int) -> None:
    import rclpy
    from rcl_interfaces.srv import SetParameters
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.exceptions import ParameterUninitializedException
    from rclpy.parameter import Parameter

    from leader_controller.node import LeaderController
    from swarm_ros import params

    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    leader = LeaderController(namespace="leader", context=context)
    asker = rclpy.create_node("asker", context=context)
    executor = SingleThreadedExecutor(context=context)
    for node in (leader, asker):
        executor.add_node(node)
    try:
        declared = params.node_defaults(params.LEADER_CONTROLLER)
        for name in declared:  # booleans, numbers, strings and arrays, every one
            try:
                value = leader.get_parameter(name).value
            except ParameterUninitializedException:  # a typed array left empty
                value = []
            (result,) = leader.set_parameters([Parameter(name, value=_another(value))])
            assert not result.successful, name
            if name not in params.READ_ONLY:  # those rclpy refuses before asking the node
                assert result.reason == (f"{name} cannot change while the leader runs: restart "
                                         "with the new value"), (name, result.reason)
            kept = leader.get_parameter_or(name, Parameter(name, value=[])).value
            assert kept == value or name in params.READ_ONLY
        k0 = leader.get_parameter("k0").value
        (same,) = leader.set_parameters([Parameter("k0", value=k0)])
        assert same.successful  # setting what it has is no change
        (sim_time,) = leader.set_parameters([Parameter("use_sim_time", value=True)])
        assert sim_time.successful  # rclpy's own, and honoured by rclpy

        # as `ros2 param set /leader/leader_controller k0 3.0` asks it, over the service
        client = asker.create_client(SetParameters, f"/leader/{params.LEADER_CONTROLLER}/set_parameters")
        deadline = time.monotonic() + 20
        while not client.service_is_ready():
            assert time.monotonic() < deadline, "no set_parameters service"
            executor.spin_once(timeout_sec=0.05)
        request = SetParameters.Request(parameters=[Parameter("k0", value=k0 + 1.0).to_parameter_msg()])
        future = client.call_async(request)
        executor.spin_until_future_complete(future, timeout_sec=20)
        (answer,) = future.result().results
        assert not answer.successful
        assert answer.reason == "k0 cannot change while the leader runs: restart with the new value"
        assert leader.get_parameter("k0").value == k0
    finally:
        executor.shutdown()
        leader.destroy_node()
        asker.destroy_node()
        rclpy.try_shutdown(context=context)


def test_bench_hops_json(capsys: pytest.CaptureFixture[str]) -> None:
    data = _json(capsys, ["bench", "hops", "--hops", "2", "3", "--duration", "2.5", "--json"])
    rows = {(r["observer"], r["hops"]): r for r in data["rows"]}
    assert set(rows) == {(m, n) for m in ("paper", "delay_aware", "ordered") for n in (2, 3)}
    assert rows[("ordered", 3)]["position_m"] < 1e-9 < rows[("delay_aware", 3)]["position_m"]
    data = _json(capsys, ["bench", "hops", "--graphs", "ring", "--robots", "5", "--duration", "2.5",
                          "--modes", "ordered", "--json"])
    (row,) = data["rows"]
    assert (row["graph"], row["robots"], row["observer"]) == ("ring", 5, "ordered")
    assert row["position_max_m"] < 1e-9 and row["formation_rmse_after_10s_m"] is None  # no 10 s
