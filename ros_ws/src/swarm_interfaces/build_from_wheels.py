"""Build swarm_interfaces (and tf2_msgs where the venv has none) into a venv of PyPI Jazzy wheels.

On a Jazzy install ``colcon build`` of ``ros_ws/`` builds swarm_interfaces like any message
package. A venv made of the PyPI wheels (``make venv``) has rclpy and the standard messages but no
ROS install to build against; this script makes one of it and builds there, with colcon, into the
venv itself (a merge install: ``lib/``, ``share/``, ``lib/python3.X/site-packages``), so that the
types import and travel over DDS with nothing sourced:

1. install the build-time wheels of ``build-requirements.txt`` (ament_cmake, rosidl's
   generators and type supports) unless they are there;
2. point the wheels' ``share/*/cmake/*Export.cmake`` files, which name the Python and numpy
   include directories of the machine the wheels were built on (``/opt/python/cp3XX-cp3XX/...``),
   at this venv's;
3. ``colcon build --merge-install --install-base <venv>`` of this package, and of the vendored
   ``vendor/tf2_msgs`` when no ``tf2_msgs`` is installed (ros2/geometry2's, Jazzy: the PyPI wheels
   have none), with ``AMENT_PREFIX_PATH`` and ``CMAKE_PREFIX_PATH`` set to the venv and its
   ``bin`` first on ``PATH``;
4. check that the built types import, and serialize through rclpy.

``make`` runs it once (its stamp file is ``.venv/.interfaces``); by hand:
``.venv/bin/python ros_ws/src/swarm_interfaces/build_from_wheels.py``. Nothing is downloaded but
the wheels, from the configured package index, at install time.
"""
from __future__ import annotations

import argparse
import importlib.metadata
import os
import re
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REQUIREMENTS = HERE / "build-requirements.txt"
TF2_MSGS = HERE / "vendor" / "tf2_msgs"
REPO_CONSTRAINTS = HERE.parents[2] / "constraints.txt"

# the wheels' build machine, in the include paths their CMake exports name
_FOREIGN_PYTHON_INCLUDE = re.compile(r"/opt/python/[^/;\"]+/include/python3\.\d+")
_FOREIGN_NUMPY_INCLUDE = re.compile(
    r"/opt/python/[^/;\"]+/lib/python3\.\d+/site-packages/numpy/_?core/include")


def say(line: str) -> None:
    print(f"swarm_interfaces: {line}", flush=True)


def _requirements() -> list[str]:
    return [ln.split("#")[0].strip() for ln in REQUIREMENTS.read_text().splitlines()
            if ln.split("#")[0].strip()]


def _missing_wheels() -> list[str]:
    missing = []
    for requirement in _requirements():
        name, _, wanted = requirement.partition("==")
        try:
            have = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            missing.append(requirement)
            continue
        if wanted and have != wanted:
            missing.append(requirement)
    return missing


def install_wheels(python: str) -> None:
    missing = _missing_wheels()
    if not missing:
        return
    say(f"installing {len(missing)} build-time wheels (ament_cmake, rosidl generators)")
    cmd = [python, "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
           "-r", str(REQUIREMENTS)]
    if REPO_CONSTRAINTS.is_file():
        cmd += ["-c", str(REPO_CONSTRAINTS)]
    subprocess.run(cmd, check=True)


def localize_cmake_exports(prefix: Path) -> int:
    """Rewrite the foreign Python and numpy include paths of ``prefix/share/*/cmake/*.cmake`` to
    this interpreter's; the number of files rewritten. Fails if a foreign path is left."""
    import numpy

    python_include = sysconfig.get_paths()["include"]
    numpy_include = numpy.get_include()
    rewritten, left = 0, []
    for path in sorted((prefix / "share").glob("*/cmake/*.cmake")):
        text = path.read_text()
        if "/opt/python/" not in text:
            continue
        new = _FOREIGN_PYTHON_INCLUDE.sub(python_include, text)
        new = _FOREIGN_NUMPY_INCLUDE.sub(numpy_include, new)
        if "/opt/python/" in new:
            left.append(str(path))
        if new != text:
            path.write_text(new)
            rewritten += 1
    if left:
        raise SystemExit(f"swarm_interfaces: unknown build-machine paths left in {', '.join(left)}")
    return rewritten


def has_package(prefix: Path, name: str) -> bool:
    """``name`` installed in ``prefix`` or in an ``AMENT_PREFIX_PATH`` prefix (a sourced Jazzy)."""
    prefixes = [prefix, *(Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p)]
    return any((p / "share/ament_index/resource_index/packages" / name).is_file() for p in prefixes)


def build_environment(prefix: Path) -> dict[str, str]:
    env = dict(os.environ)
    for name in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        env[name] = os.pathsep.join([str(prefix), *(p for p in env.get(name, "").split(os.pathsep)
                                                    if p and p != str(prefix))])
    env["PATH"] = os.pathsep.join([str(prefix / "bin"), env.get("PATH", "/usr/bin:/bin")])
    env["PYTHONPATH"] = ""  # the venv's own site-packages, not a caller's
    env.pop("COLCON_HOME", None)
    env["COLCON_HOME"] = str(prefix / ".swarm_interfaces" / "colcon_home")  # no user defaults
    return env


def colcon_build(prefix: Path, paths: list[Path], env: dict[str, str]) -> None:
    work = prefix / ".swarm_interfaces"
    cmd = [str(prefix / "bin" / "colcon"), "--log-base", str(work / "log"), "build",
           "--merge-install", "--install-base", str(prefix), "--build-base", str(work / "build"),
           "--paths", *map(str, paths), "--event-handlers", "console_direct-", "console_cohesion-",
           "--cmake-args", "-DBUILD_TESTING=OFF", "-DCMAKE_BUILD_TYPE=Release",
           f"-DPython3_EXECUTABLE={prefix / 'bin' / 'python3'}"]
    proc = subprocess.run(cmd, env=env, cwd=work, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.stderr.write(proc.stdout[-6000:] + proc.stderr[-6000:])
        raise SystemExit(f"swarm_interfaces: colcon build failed (logs: {work / 'log'})")


CHECK = """
from rclpy.serialization import deserialize_message, serialize_message
from swarm_interfaces.msg import LeaderEstimate
from tf2_msgs.msg import TFMessage
m = LeaderEstimate(valid=True, x=1.0, omega_rate=-2.0)
assert deserialize_message(serialize_message(m), LeaderEstimate) == m
assert deserialize_message(serialize_message(TFMessage()), TFMessage) == TFMessage()
"""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--prefix", type=Path, default=Path(sys.prefix),
                        help="the venv to build into (default: this interpreter's)")
    args = parser.parse_args(argv)
    prefix = args.prefix.resolve()
    python = str(prefix / "bin" / "python")
    start = time.monotonic()
    install_wheels(python)
    localize_cmake_exports(prefix)
    paths = [HERE]
    if not has_package(prefix, "tf2_msgs") or (prefix / "share/tf2_msgs/.swarm_interfaces").is_file():
        paths.append(TF2_MSGS)
    (prefix / ".swarm_interfaces").mkdir(exist_ok=True)
    say(f"colcon build of {', '.join(p.name for p in paths)} into {prefix}")
    env = build_environment(prefix)
    colcon_build(prefix, paths, env)
    if TF2_MSGS in paths:  # ours: rebuilt with swarm_interfaces next time too
        (prefix / "share/tf2_msgs/.swarm_interfaces").write_text("built from ros_ws vendor/tf2_msgs\n")
    subprocess.run([python, "-c", CHECK], env=env, check=True)
    say(f"built in {time.monotonic() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
