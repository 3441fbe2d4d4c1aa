"""ament_python build of the repository's top-level ``bringup_scripts`` package (symlinked, not copied)."""
from ament_setup import setup_package

setup_package(
    __file__,
    package_data={"bringup_scripts": ["topologies/*.yaml"]},
    entry_points={"console_scripts": ["swarm = bringup_scripts.cli:main"],
                  "pytest11": ["slipswarm = bringup_scripts.testing"]},
)
