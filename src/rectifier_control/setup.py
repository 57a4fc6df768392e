"""Installs rectifier_control as an ament_python package: modules, console scripts in lib/rectifier_control, launch and config files."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "rectifier_control"

# Console scripts land in lib/rectifier_control (setup.cfg), where `ros2 run rectifier_control NAME` looks.
CONSOLE_SCRIPTS = [
    "rectifier_driver_node = rectifier_control.nodes.driver_node:main",
    "rectifier_controller_node = rectifier_control.nodes.controller_node:main",
    "rectifier_experiment = rectifier_control.cli.rectifier_experiment:main",
    "rectifier_design = rectifier_control.cli.rectifier_design:main",
    "rectifier_sync = rectifier_control.cli.rectifier_sync:main",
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
