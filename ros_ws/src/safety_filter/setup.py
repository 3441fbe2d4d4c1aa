"""ament_python build of the repository's top-level ``safety_filter`` package (symlinked, not copied)."""
from ament_setup import setup_package

setup_package(
    __file__,
    entry_points={"console_scripts": ["safety_filter = safety_filter.node:main"]},
)
