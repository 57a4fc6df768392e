"""Installs amb_bringup as an ament_python package: the orchestration on top of every other package
(scenarios and their runner, run metrics, reports, the demo, launch files)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "amb_bringup"

# Console scripts land in lib/amb_bringup (setup.cfg), where `ros2 run amb_bringup NAME` looks.
CONSOLE_SCRIPTS = [
    "experiment = amb_bringup.cli.experiment:main",
    "identify = amb_bringup.cli.identify:main",
    "report = amb_bringup.cli.report:main",
    "demo = amb_bringup.cli.demo:main",
    "realtime_loop = amb_bringup.loop_host:main",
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
        (f"share/{PACKAGE}/scenarios", glob("scenarios/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="AMB toolkit maintainers",
    maintainer_email="maintainers@amb-toolkit.org",
    license="Apache-2.0",
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
