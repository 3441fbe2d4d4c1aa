"""ament_python build of the repository's top-level ``safety_filter`` package (symlinked, not copied).

Name, version, description, maintainer and license come from package.xml: one place for each.
"""
from pathlib import Path
from xml.etree import ElementTree

from setuptools import setup

manifest = ElementTree.parse(Path(__file__).with_name("package.xml")).getroot()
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
    packages=[name],
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{name}"]),
        (f"share/{name}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    entry_points={
        "console_scripts": [
            "safety_filter = safety_filter.node:main",
        ],
    },
)
