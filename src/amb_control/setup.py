"""Installs amb_control as an ament_python package: modules, console scripts in lib/amb_control, launch and config files."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "amb_control"

# Console scripts land in lib/amb_control (setup.cfg), where `ros2 run amb_control NAME` looks.
CONSOLE_SCRIPTS = [
    "amb_stabilizer_node = amb_control.nodes.stabilizer_node:main",
    "amb_addon_node = amb_control.nodes.addon_node:main",
    "amb_reference_node = amb_control.nodes.reference_node:main",
    "fault_monitor_node = amb_control.nodes.fault_monitor_node:main",
    "design = amb_control.cli.design:main",
    "analyze = amb_control.cli.analyze:main",
]

# The add-on plug-ins (amb_control/addons/registry.py), found by kind name as pluginlib finds a
# manifest's classes: one line per kind, pointing at the module's ``PLUGIN``.
ADDON_PLUGINS = [
    "repetitive = amb_control.addons.repetitive:PLUGIN",
    "peak = amb_control.addons.peak:PLUGIN",
    "phase_comp = amb_control.addons.phase_comp:PLUGIN",
    "afc = amb_control.addons.afc:PLUGIN",
    "adaptive_im = amb_control.addons.adaptive_im:PLUGIN",
    "rhac = amb_control.addons.rhac:PLUGIN",
    "decoupling = amb_control.addons.decoupling:PLUGIN",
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
    entry_points={"console_scripts": CONSOLE_SCRIPTS, "amb_control.addons": ADDON_PLUGINS},
)
