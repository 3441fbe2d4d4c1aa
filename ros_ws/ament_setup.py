"""The one ``setup()`` of every ament_python package in ``ros_ws/src`` (each links this file).

A package's ``setup.py`` names only what is its own (entry points, package data); name, version,
description, maintainer and license come from its ``package.xml``: one place for each fact.
colcon runs each ``setup.py`` from its own directory, where this file is linked, so the import
needs no path manipulation.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any
from xml.etree import ElementTree

from setuptools import find_packages, setup


def setup_package(here: str, **own: Any) -> None:
    """``setup()`` of the package whose ``setup.py`` is ``here``, with its ``own`` arguments
    (``entry_points``, ``package_data``) added to what its package.xml says."""
    manifest = ElementTree.parse(Path(here).with_name("package.xml")).getroot()
    # launch files of the package's launch/ folder, where `ros2 launch <package>` finds them
    launch = sorted(f"launch/{p.name}" for p in Path(here).with_name("launch").glob("*.launch.py"))
    name = manifest.findtext("name")
    maintainer = manifest.find("maintainer")
    if maintainer is None:
        raise SystemExit(f"{name}/package.xml: no <maintainer>")
    setup(
        name=name,
        version=manifest.findtext("version"),
        description=manifest.findtext("description"),
        maintainer=maintainer.text,
        maintainer_email=maintainer.get("email"),
        license=manifest.findtext("license"),
        # the package and its sub-packages (bringup_scripts' rooms), found through the symlink
        packages=[name, *(f"{name}.{sub}" for sub in find_packages(str(Path(here).with_name(name))))],
        data_files=[
            ("share/ament_index/resource_index/packages", [f"resource/{name}"]),
            (f"share/{name}", ["package.xml"]),
            *([(f"share/{name}/launch", launch)] if launch else []),
        ],
        install_requires=["setuptools"],
        zip_safe=False,
        **own,
    )
