"""``ros2 launch [--show-args] PACKAGE FILE NAME:=VALUE ...`` on the vendored Jazzy ``launch`` and ``launch_ros``.

What ``ros2 launch`` (ros2launch, ros2/launch_ros@jazzy: ``command/launch.py`` and
``api/api.py``) does, without ros2cli (no wheel): find FILE in the ament share directory of
PACKAGE, include it in a ``LaunchDescription`` with the arguments, and run it through
``launch.LaunchService``; the exit code is the service's. Only this process puts
tests/vendor on ``sys.path`` (not ``PYTHONPATH``): the processes the launch starts do not see
the vendored packages.

``launch_ros.actions`` imports ``composition_interfaces`` (for composable-node containers),
which has no wheel: a stand-in module answers that import, and refuses to make a request
(docs/launch.md, "Under the real launch").
"""
from __future__ import annotations

import os
import sys
import types
from pathlib import Path

VENDOR = Path(__file__).resolve().parents[1] / "vendor"
NO_COMPOSITION = ("composable nodes cannot run from the PyPI wheels: composition_interfaces has "
                  "no wheel, nor has the C++ container of rclcpp_components (docs/launch.md)")


def _refuse(*_args: object, **_kwargs: object) -> None:
    raise RuntimeError(NO_COMPOSITION)


def stand_in_composition_interfaces() -> None:
    """``composition_interfaces.srv`` with the names launch_ros reads at import time (the
    service type of ``LoadComposableNodes`` and its request, in annotations); any use fails."""
    if "composition_interfaces" in sys.modules:
        return
    try:
        import composition_interfaces.srv  # noqa: F401  (a real one: use it)
        return
    except ImportError:
        pass
    srv = types.ModuleType("composition_interfaces.srv")
    for name in ("LoadNode", "UnloadNode", "ListNodes"):
        service = type(name, (), {"__init__": _refuse, "__doc__": NO_COMPOSITION})
        service.Request = type(f"{name}_Request", (), {"__init__": _refuse})  # type: ignore[attr-defined]
        service.Response = type(f"{name}_Response", (), {"__init__": _refuse})  # type: ignore[attr-defined]
        setattr(srv, name, service)
    package = types.ModuleType("composition_interfaces")
    package.__doc__ = f"stand-in: {NO_COMPOSITION}"
    package.srv = srv  # type: ignore[attr-defined]
    sys.modules.update({"composition_interfaces": package, "composition_interfaces.srv": srv})


def use_vendored() -> None:
    """The vendored ``launch`` and ``launch_ros`` first on this process's path."""
    for name in ("launch_ros", "launch"):
        sys.path.insert(0, str(VENDOR / name))
    stand_in_composition_interfaces()


def show_args(path: str) -> int:
    """``ros2 launch ... --show-args``: ros2launch's ``print_arguments_of_launch_description``."""
    from launch.launch_description_sources import get_launch_description_from_any_launch_file

    print("Arguments (pass arguments as '<name>:=<value>'):")
    for argument in get_launch_description_from_any_launch_file(path).get_launch_arguments():
        print(f"\n    '{argument.name}':\n        {argument.description}")
        if argument.default_value is not None:
            shown = " + ".join(token.describe() for token in argument.default_value)
            print(f"        (default: {shown})")
    return 0


def main(argv: list[str]) -> int:
    use_vendored()
    from ament_index_python.packages import get_package_share_directory

    import launch
    from launch.actions import IncludeLaunchDescription
    from launch.launch_description_sources import AnyLaunchDescriptionSource

    showing = argv[:1] == ["--show-args"]
    package, file_name, *arguments = argv[1:] if showing else argv
    found = [os.path.join(root, name) for root, _, files in
             os.walk(get_package_share_directory(package)) for name in files if name == file_name]
    if len(found) != 1:
        print(f"ros2_launch: {file_name} found {len(found)} times in {package}", file=sys.stderr)
        return 1
    if showing:
        return show_args(found[0])
    parsed = dict(a.split(":=", 1) for a in arguments)  # ros2launch: the last one wins
    service = launch.LaunchService(argv=arguments, noninteractive=True)
    service.include_launch_description(launch.LaunchDescription([
        IncludeLaunchDescription(AnyLaunchDescriptionSource(found[0]),
                                 launch_arguments=parsed.items())]))
    return service.run()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
