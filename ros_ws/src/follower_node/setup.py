"""ament_python build of the repository's top-level ``follower_node`` package (symlinked, not copied)."""
from ament_setup import setup_package

setup_package(
    __file__,
    entry_points={"console_scripts": ["follower_node = follower_node.node:main"]},
)
