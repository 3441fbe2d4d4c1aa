"""ament_python build of the repository's top-level ``leader_controller`` package (symlinked, not copied)."""
from ament_setup import setup_package

setup_package(
    __file__,
    entry_points={"console_scripts": ["leader_controller = leader_controller.node:main",
                                      "reference_robot = leader_controller.reference_node:main"]},
)
