"""ament_python build of the repository's top-level ``sim_robot`` package (symlinked, not copied)."""
from ament_setup import setup_package

setup_package(
    __file__,
    entry_points={"console_scripts": ["sim_robot = sim_robot.node:main"]},
)
