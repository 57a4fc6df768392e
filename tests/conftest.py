"""Session-wide test setup: an isolated DDS domain per test session (per worker under
pytest-xdist), and the commissioning LQGi and add-on designs that the graph tests use, built once
per session even when several workers ask for them."""

import contextlib
import fcntl
import os
import pickle
import shutil
import tempfile

import pytest

# Each test session gets its own DDS domain on localhost, so that two suites (or a suite and a
# demo) running on one machine never hear each other's topics. Node processes inherit it. Under
# pytest-xdist the workers inherit the controller's domain and worker N moves N domains on, or two
# workers' graphs would exchange /amb/sensors; past 101 (the last ROS 2 documents as safe on Linux)
# it wraps to 1, never to 0, the default domain.
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
if os.environ.get("PYTEST_XDIST_WORKER", "").startswith("gw"):
    _domain = int(os.environ["ROS_DOMAIN_ID"]) + int(os.environ["PYTEST_XDIST_WORKER"][2:])
    os.environ["ROS_DOMAIN_ID"] = str(_domain if _domain <= 101 else 1 + (_domain - 1) % 101)
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
# One BLAS thread per process: the suite runs node processes (and, under pytest-xdist, workers)
# side by side on few cores, where OpenBLAS's spinning threads only take CPU from each other (the
# order study: the same wall time with one thread, 79 s of CPU against 116 s with two).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# The session's ROS 2 log files (every node process's and every test node's): removed after a
# passing session, kept and named after a failing one. Workers inherit the controller's.
SESSION_LOG_DIR = None
if "ROS_LOG_DIR" not in os.environ:
    os.environ["ROS_LOG_DIR"] = SESSION_LOG_DIR = tempfile.mkdtemp(prefix="amb-ros-log-")


def pytest_sessionfinish(session, exitstatus):
    if SESSION_LOG_DIR and exitstatus == 0:
        shutil.rmtree(SESSION_LOG_DIR, ignore_errors=True)


def pytest_terminal_summary(terminalreporter, exitstatus):
    if SESSION_LOG_DIR and exitstatus != 0:
        terminalreporter.write_line(f"ROS 2 log files of this session (ROS_LOG_DIR): {SESSION_LOG_DIR}")


# Under pytest-xdist whole files are handed out in collection order, two at a time per worker: the
# longest (one to five minutes of a worker each, measured on a 2-core machine) go first, so that
# short files even out the end. The swap/fault runs and the identification pipeline open the two
# workers; the files that reuse the recorded table 3 follow its first user. The rest keep their
# order (the Makefile turns off xdist's reordering by test count, which put these last).
LONG_FILES = (
    "tests/amb_bringup/test_afc_experiment.py",
    "tests/amb_driver/test_swap_faults_cli.py",
    "tests/amb_ident/test_pipeline.py",
    "tests/amb_driver/test_recording.py",
    "tests/amb_bringup/test_adaptive_im_experiment.py",
    "tests/amb_control/test_fault_monitor_graph.py",
    "tests/amb_bringup/test_cutting_graph.py",
    "tests/amb_bringup/test_adaptive_experiment.py",
    "tests/rectifier/test_rectifier_experiment_cli.py",
    "tests/amb_ident/test_recorder_node.py",
    "tests/amb_control/test_addon_graph.py",
    "tests/amb_control/test_repetitive.py",
    "tests/amb_control/test_stabilizer_graph.py",
    "tests/amb_driver/test_scenario_excitation.py",
    "tests/amb_bringup/test_ros2_cli.py",
)


def pytest_collection_modifyitems(session, config, items):
    if "PYTEST_XDIST_WORKER" in os.environ:
        rank = {path: i for i, path in enumerate(LONG_FILES)}
        items.sort(key=lambda item: rank.get(item.nodeid.split("::")[0], len(rank)))  # stable


def built_once(tmp_path_factory, name, build):
    """``build(directory)``'s result, built once per test session.

    Serially this is ``build(tmp_path_factory.mktemp(name))``. Under pytest-xdist the first worker
    to ask builds into a directory all workers share (the parent of their base temporary
    directories) while holding a lock on it; the others wait and load the pickled result, so a
    43 s design is not repeated on every worker of a 2-core machine."""
    if "PYTEST_XDIST_WORKER" not in os.environ:
        return build(tmp_path_factory.mktemp(name))
    root = tmp_path_factory.getbasetemp().parent / f"shared-{name}"
    with open(f"{root}.lock", "w") as lock, contextlib.ExitStack() as unlock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        unlock.callback(fcntl.flock, lock, fcntl.LOCK_UN)
        done = root / "result.pickle"
        if done.exists():
            return pickle.loads(done.read_bytes())
        shutil.rmtree(root, ignore_errors=True)  # what a failed attempt left (a half-recorded run)
        root.mkdir()
        result = build(root)
        done.write_bytes(pickle.dumps(result))
        return result


@pytest.fixture(scope="session")
def controller_file(tmp_path_factory):
    """The default weighted LQGi from the rig's reduced model (what ``experiment`` designs)."""
    from amb_control.cli.design import design_from_file, reduce_rig
    from amb_control.lqgi import LQGiDesignParams

    def build(d):
        reduce_rig(d / "model.npz")
        design_from_file(d / "model.npz", d / "lqgi.npz", LQGiDesignParams())
        return d / "lqgi.npz"

    return built_once(tmp_path_factory, "commissioning", build)


@pytest.fixture(scope="session")
def addon_file(tmp_path_factory):
    """Add-on designs (repetitive, peak, phase_comp on one inversion filter) with their LQGi.

    The base stands in for the identified model: the rig reduced to 32 states (the identified
    model's order) with W_r bounding its error at standstill, as an identification at 0 Hz does.
    (The commissioning model's W_r also covers the gyroscopic change up to 350 Hz; it exceeds 1 at
    the harmonics, where T_rep of eq. 3.8 tends to W_r, so no add-on can be robust against it.)"""
    from amb_control.addons.plug_in_repetitive import design_addon
    from amb_control.cli.design import design_from_file, reduce_rig
    from amb_control.lqgi import LQGiDesignParams

    def build(d):
        reduce_rig(d / "model.npz", order=32, bound_speeds_hz=[0.0])
        controller_file = d / "lqgi.npz"
        design_from_file(d / "model.npz", controller_file, LQGiDesignParams())
        figures = {}
        previous = None
        for kind in ("repetitive", "peak", "phase_comp"):
            out = d / f"addon_{kind}.npz"
            figures[kind] = design_addon(kind, str(d / "model.npz"), str(controller_file), str(out),
                                         inversion_file=previous)
            previous = str(out)
        return {"path": d / "addon_phase_comp.npz", "figures": figures, "model": d / "model.npz",
                "controller": controller_file}

    return built_once(tmp_path_factory, "addon", build)


@pytest.fixture(scope="session")
def commissioning_addon_file(controller_file, tmp_path_factory):
    """A repetitive add-on designed honestly on the commissioning model and its LQGi: its small-gain
    condition holds (eq. 3.2), but against that model's W_r, which also carries the gyroscopic change
    up to 350 Hz, its T_rep of eq. 3.8 peaks at about 3 near the first bending mode, so it is not
    robust and must never go live. Rig stability is checked at standstill only (the design is
    never run)."""
    from amb_control.addons.plug_in_repetitive import design_addon

    def build(d):
        out = d / "addon_commissioning_repetitive.npz"
        figures = design_addon("repetitive", str(controller_file.with_name("model.npz")), str(controller_file),
                               str(out), speeds_hz=(0.0,))
        return {"path": out, "figures": figures}

    return built_once(tmp_path_factory, "commissioning_addon", build)


@pytest.fixture(scope="session")
def recorded_table3(addon_file, tmp_path_factory):
    """``experiment run table3 --record DIR --json`` once, on short runs: 0.2 s settling, 0.1 s
    measured (20 periods of the 200 Hz lines). Offline, every run's worst-axis RMS over 0.2-0.3 s
    is within 13 % of its RMS over 0.6-0.8 s, and each of test_table3_on_the_graph's bounds holds
    there by a third or more (the tightest: the LQGi levitating, 0.40 um against 0.6; the
    repetitive spinning and tracking, 0.66 um against 1.0). Returns
    its JSON result and the record directory, shared by the table-3 checks and the recording checks
    (eight graphs, too long to run twice)."""
    import json

    from amb_driver.framework.node_processes import executable_path
    from amb_driver.rig import load_rig
    from experiment_process import run_experiment

    def build(d):
        record = d / "run"
        settle_s, duration_s = 0.2, 0.1
        rate_hz = load_rig().sampling.rate_hz
        cmd = [str(executable_path("amb_bringup", "experiment")), "run", "table3", "--controller",
               str(addon_file["controller"]), "--addon", str(addon_file["path"]), "--settle", str(settle_s),
               "--duration", str(duration_s), "--record", str(record), "--json"]
        stdout, stderr = run_experiment(cmd, 900, "experiment run table3")
        print(stderr[-1500:])  # the runs' wall times: shown on a failure, or with -s -n 0 (one process)
        return {"result": json.loads(stdout.strip().splitlines()[-1]), "record": record,
                "stderr": stderr, "settle_samples": round(settle_s * rate_hz),
                "n_samples": round((settle_s + duration_s) * rate_hz)}

    return built_once(tmp_path_factory, "table3", build)


@pytest.fixture(scope="session")
def adaptive_im_file(addon_file, tmp_path_factory):
    """The adaptive internal model's design (ch. 6) for the add-on pair's LQGi: F of eq. 6.5 by
    band-limited model matching, the observer of eq. 6.6, eq. 6.4 over 30-300 Hz for two notches."""
    from amb_control.addons.adaptive_im import design_adaptive_im

    def build(d):
        out = d / "adaptive_im.npz"
        figures = design_adaptive_im(str(addon_file["model"]), str(addon_file["controller"]), str(out))
        return {"path": out, "figures": figures}

    return built_once(tmp_path_factory, "adaptive_im", build)


@pytest.fixture(scope="session")
def prediction_files(addon_file, tmp_path_factory):
    """The two ch. 7 designs for the add-on pair's LQGi: ``design rhac`` (h = 30, R = 1e-9) and
    ``design decoupling`` (the robust inverse), with their figures."""
    from amb_control.addons.decoupling import design_decoupling
    from amb_control.addons.rhac import design_rhac

    def build(d):
        model, controller = str(addon_file["model"]), str(addon_file["controller"])
        return {"rhac": d / "rhac.npz", "decoupling": d / "decoupling.npz",
                "rhac_figures": design_rhac(model, controller, str(d / "rhac.npz")),
                "decoupling_figures": design_decoupling(model, controller, str(d / "decoupling.npz"))}

    return built_once(tmp_path_factory, "prediction", build)
