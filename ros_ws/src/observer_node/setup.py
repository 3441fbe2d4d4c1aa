"""ament_python build of the repository's top-level ``observer_node`` package (symlinked, not copied)."""
from ament_setup import setup_package

setup_package(
    __file__,
    entry_points={"console_scripts": ["observer_node = observer_node.node:main"]},
)
