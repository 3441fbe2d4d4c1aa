"""ament_python build of the repository's top-level ``batch_engine`` package (symlinked, not copied)."""
from ament_setup import setup_package

setup_package(__file__)
