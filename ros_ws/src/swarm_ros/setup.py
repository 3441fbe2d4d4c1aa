"""ament_python build of the repository's top-level ``swarm_ros`` package (symlinked, not copied)."""
from ament_setup import setup_package

setup_package(
    __file__,
    package_data={"swarm_ros": ["*.xml", "*.yaml"]},
)
