"""Installs amb_driver as an ament_python package: modules, console scripts in lib/amb_driver, launch and config files."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "amb_driver"

# Console scripts land in lib/amb_driver (setup.cfg), where `ros2 run amb_driver NAME` looks.
CONSOLE_SCRIPTS = [
    "amb_driver_node = amb_driver.nodes.driver_node:main",
    "amb_bag_recorder_node = amb_driver.nodes.bag_recorder_node:main",
    "rig_info = amb_driver.cli.rig_info:main",
    "reference_target = amb_driver.reference_target:main",
]

# The driver's backends by name, the `backend` parameter's choices (amb_driver.backends.BackendRegistry
# reads them): this list is the registry's manifest, as a pluginlib XML file is ros2_control's. A
# backend in another package registers itself in that package's setup.py under the same group.
DRIVER_BACKENDS = [
    "simulator = amb_driver.simulator_backend:SIMULATOR",
    "replay = amb_driver.replay:REPLAY",
    "target = amb_driver.target_backend:TARGET",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.py") + glob("launch/*.xml") + glob("launch/*.yaml")),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="AMB toolkit maintainers",
    maintainer_email="maintainers@amb-toolkit.org",
    license="Apache-2.0",
    entry_points={"console_scripts": CONSOLE_SCRIPTS, "amb_driver.backends": DRIVER_BACKENDS},
)
