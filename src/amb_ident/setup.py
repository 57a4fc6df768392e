"""Installs amb_ident as an ament_python package: modules, console scripts in lib/amb_ident, launch and config files."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "amb_ident"

# Console scripts land in lib/amb_ident (setup.cfg), where `ros2 run amb_ident NAME` looks.
CONSOLE_SCRIPTS = [
    "ident_recorder_node = amb_ident.nodes.recorder_node:main",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.py") + glob("launch/*.xml") + glob("launch/*.yaml")),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="AMB toolkit maintainers",
    maintainer_email="maintainers@amb-toolkit.org",
    license="Apache-2.0",
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
