"""The workspace is a normal ROS 2 workspace: six packages in the ament index, executables where
`ros2 run` looks for them, and manifests a stock Jazzy toolchain accepts."""

import importlib
import importlib.metadata
import os
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix, get_packages_with_prefixes
from catkin_pkg.package import parse_package

WORKSPACE = Path(os.environ["AMB_WORKSPACE"])
PACKAGES = ["amb_msgs", "amb_driver", "amb_ident", "amb_control", "rectifier_control", "amb_bringup"]
PYTHON_PACKAGES = PACKAGES[1:]


def test_ament_index_lists_all_six_packages():
    index = get_packages_with_prefixes()
    for name in PACKAGES:
        assert name in index, f"{name} missing from the ament index"
        assert Path(index[name]) == WORKSPACE / "install" / name


@pytest.mark.parametrize("name", PACKAGES)
def test_manifest_is_format_3_with_declared_dependencies(name):
    package = parse_package(str(WORKSPACE / "src" / name / "package.xml"))
    assert package.package_format == 3
    assert package.name == name
    assert package.exec_depends or package.build_depends, f"{name} declares no dependencies"
    if name != "amb_msgs":
        assert package.get_build_type() == "ament_python"
        assert {"rclpy", "amb_msgs"} <= {d.name for d in package.exec_depends}


@pytest.mark.parametrize("name", PYTHON_PACKAGES)
def test_console_scripts_are_where_ros2_run_looks(name):
    """`ros2 run PKG EXE` runs <prefix>/lib/PKG/EXE; each registered entry point must be there,
    executable, and point at a module that imports and has the named function."""
    prefix = Path(get_package_prefix(name))
    scripts = [ep for ep in importlib.metadata.distribution(name).entry_points
               if ep.group == "console_scripts"]
    for ep in scripts:
        exe = prefix / "lib" / name / ep.name
        assert exe.is_file() and os.access(exe, os.X_OK), f"{exe} missing or not executable"
        module = importlib.import_module(ep.module)
        assert callable(getattr(module, ep.attr)), f"{ep.value} is not callable"
    listed = sorted(p.name for p in (prefix / "lib" / name).glob("*") if p.is_file())
    assert listed == sorted(ep.name for ep in scripts), "stray or missing files in lib/" + name


@pytest.mark.parametrize("name", PYTHON_PACKAGES)
def test_launch_and_config_are_installed(name):
    share = Path(get_package_prefix(name)) / "share" / name
    assert (share / "package.xml").is_file()
    for kind in ("launch", "config"):
        for src in (WORKSPACE / "src" / name / kind).glob("*"):
            assert (share / kind / src.name).exists(), f"{src} is not installed"


def test_python_sources_are_the_installed_modules():
    """--symlink-install: the installed modules are the sources, so an edit needs no rebuild."""
    for name in PYTHON_PACKAGES:
        module = importlib.import_module(name)
        assert Path(module.__file__).resolve().is_relative_to(WORKSPACE / "src" / name)


def test_env_points_fast_dds_at_the_shipped_graph_profile():
    """scripts/env.sh sets FASTRTPS_DEFAULT_PROFILES_FILE to the installed profile when it is unset,
    and leaves a user's own alone; the profile re-announces participants every 0.25 s."""
    import subprocess
    import xml.etree.ElementTree as ET

    profile = Path(get_package_prefix("amb_driver")) / "share" / "amb_driver" / "config" / "fastdds_graph.xml"
    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    lease = ET.parse(profile).getroot().find("p:participant/p:rtps/p:builtin/p:discovery_config/p:leaseAnnouncement", ns)
    assert (lease.find("p:sec", ns).text, lease.find("p:nanosec", ns).text) == ("0", "250000000")
    script = f"source {WORKSPACE / 'scripts' / 'env.sh'} >/dev/null && echo $FASTRTPS_DEFAULT_PROFILES_FILE"
    clean = {"PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", "/root")}
    shown = subprocess.run(["bash", "-c", script], env=clean, capture_output=True, text=True, timeout=120)
    assert shown.stdout.strip() == str(profile), shown.stderr
    own = subprocess.run(["bash", "-c", script], env={**clean, "FASTRTPS_DEFAULT_PROFILES_FILE": "/mine.xml"},
                         capture_output=True, text=True, timeout=120)
    assert own.stdout.strip() == "/mine.xml", own.stderr
