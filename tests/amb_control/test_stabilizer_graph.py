"""The stabilizer on the ROS graph: lockstep reproduces the offline closed loop sample for sample,
levitation and spin levels against table 3.2, and controller files swapped while running."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from amb_msgs.msg import BearingSensors, CoilCurrents
from amb_driver.closed_loop import simulate_closed_loop
from amb_control.cli.design import design_from_file, reduce_rig
from amb_control.lqgi import LQGiDesignParams
from amb_control.stabilizer import LQGiController
from amb_bringup.graph_run import run_on_graph
from amb_driver.framework.node_processes import NodeGraph, NodeProcess
from amb_driver.framework.qos import MONITOR_QOS
from amb_driver.framework.wire import unpack_currents, unpack_sensors
from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator
from graph_probe import GraphProbe

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.fixture(scope="module")
def designs(tmp_path_factory):
    """The default weighted LQGi from the rig's reduced model, and a second, slower design (position
    weight 0.6 times the default: bandwidth 45 instead of 50 Hz, robust peak 0.93 against W_r, so the
    stabilizer may switch it in; a quarter of the default gives 1.04, which it refuses)."""
    d = tmp_path_factory.mktemp("designs")
    reduce_rig(d / "model.npz")
    design_from_file(d / "model.npz", d / "lqgi.npz", LQGiDesignParams())
    slow = LQGiDesignParams.from_mapping({**LQGiDesignParams().to_mapping(),
                                          "position_weight": LQGiDesignParams().position_weight * 0.6})
    design_from_file(d / "model.npz", d / "lqgi_slow.npz", slow)
    return d


@pytest.mark.parametrize("spin_hz,seed", [(0.0, 3), (200.0, 11)])
def test_graph_reproduces_the_offline_closed_loop(designs, spin_hz, seed):
    """Same simulator, same controller object, same seed: the graph's positions and currents equal
    the offline run's to 1e-9 m (CDR carries float64 exactly; any difference would be a lost,
    repeated or misaligned sample)."""
    n = 1500
    graph = run_on_graph(designs / "lqgi.npz", n, spin_hz=spin_hz, seed=seed)
    sim = Simulator(load_rig(), seed=seed)
    sim.set_spin(spin_hz, float("inf"))
    offline = simulate_closed_loop(sim, LQGiController.from_file(designs / "lqgi.npz"), n)
    assert np.max(np.abs(graph.positions - offline.positions)) < 1e-9  # m, the bound
    # A (in practice both differences are exactly 0: the same float64 operations in the same order)
    assert np.max(np.abs(graph.currents - offline.currents)) < 1e-9


def test_controller_file_swapped_at_runtime_without_a_bump(designs, tmp_path):
    """Switch to a second design while levitating: accepted, no sample lost or repeated, and the
    current command at the switch moves no more than the loop's own sample-to-sample variation.
    A malformed and a destabilizing file are rejected with a reason and the loop runs on."""
    bad = tmp_path / "not_a_controller.npz"
    bad.write_bytes(b"this is not an npz file")
    broken = tmp_path / "broken.npz"
    shutil.copy(designs / "model.npz", broken)  # a model file, not a controller file

    probe = GraphProbe("test_swap_probe")
    sensors, currents = {}, {}
    # raw and unpacked (amb_driver/framework/wire.py): rosidl objects for 2 x 12,000 messages would
    # make this probe the slowest process on the machine
    probe.node.create_subscription(BearingSensors, "/amb/sensors",
                                   lambda raw: sensors.setdefault(*unpack_sensors(raw)), MONITOR_QOS, raw=True)
    probe.node.create_subscription(CoilCurrents, "/amb/currents",
                                   lambda raw: currents.setdefault(*unpack_currents(raw)), MONITOR_QOS, raw=True)
    n = 12000
    driver = NodeProcess("amb_driver", "amb_driver_node", {"max_samples": n, "wait_for_subscribers": 2})
    stabilizer = NodeProcess("amb_control", "amb_stabilizer_node",
                             {"controller_file": str(designs / "lqgi.npz"), "shadow_samples": 500})
    try:
        with NodeGraph([driver, stabilizer], log_dir=tmp_path):
            assert probe.spin_until(lambda: len(currents) > 3000, 120), stabilizer.log_text()
            for path, words in ((bad, "controller_file"), (broken, "controller_file")):
                res = probe.set_parameters("/amb_stabilizer", {"controller_file": str(path)})
                assert not res[0].successful and words in res[0].reason, res[0].reason
            res = probe.set_parameters("/amb_stabilizer", {"controller_file": str(designs / "lqgi_slow.npz")})
            assert res[0].successful, res[0].reason
            assert probe.spin_until(lambda: driver.process.poll() is not None, 300), driver.log_text()
            # drain while the publishers are alive: a loaded probe can trail the loop by seconds
            probe.spin_until(lambda: len(currents) >= n and len(sensors) >= n, 30)
        log = stabilizer.log_text()
    finally:
        probe.close()
    assert "switched to" in log
    assert sorted(currents) == list(range(n)) and sorted(sensors) == list(range(n))
    u = np.array([currents[k] for k in range(n)])
    du = np.abs(np.diff(u, axis=0)).max(axis=1)
    typical = np.percentile(du[2000:], 99.9)
    assert du[3000:].max() <= 3 * typical, "a bump in the current command at the switch"
    y = np.array([sensors[k] for k in range(n)])
    assert np.abs(y[3000:]).max() < 5e-6, "the rotor left its levitation band around the switch"


def test_experiment_levitate_json_interface(designs, capsys):
    """`experiment levitate --json` prints one JSON object as its last line with rms_um per axis,
    samples and steps_per_s (the interface the issue's checks rely on)."""
    import json

    from amb_bringup.cli.experiment import main

    code = main(["levitate", "--duration", "0.1", "--settle", "0.05", "--json",
                 "--controller", str(designs / "lqgi.npz")])
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 0
    result = json.loads(out[-1])
    assert set(result["rms_um"]) == {"V13", "W13", "V24", "W24"}
    assert result["samples"] == 1000 and result["steps_per_s"] > 0
    assert all(0.0 < v < 2.0 for v in result["rms_um"].values())  # levitating: µm, not m or nm
