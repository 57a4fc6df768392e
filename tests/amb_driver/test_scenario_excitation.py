"""A scenario run with a reference excitation (sec. 2.3): the identification recorder joins the run's
graph, excites from the run's `at_s` for `duration_s`, and records its experiment bag beside the
run's bag; both bags hold the excitation as it was published, and the experiment bag is one
`identify bag` reads."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from amb_driver.framework.bags import read_topic
from amb_driver.framework.node_processes import executable_path
from amb_ident.experiment_bag import read_experiment

pytestmark = pytest.mark.ros

SCENARIO = """\
scenario: excited
controller: {controller}
metrics: [rms_um, samples]
runs:
  - name: excited
    settle_s: 0.1
    duration_s: 0.2
    excitation: {{at_s: 0.15, duration_s: 0.1, signal: prbs, amplitude_m: 2.0e-6, seed: 5}}
"""


@pytest.mark.timeout(600)
def test_an_excitation_in_a_scenario_is_applied_recorded_and_identifiable(controller_file, tmp_path):
    path = tmp_path / "excited.yaml"
    path.write_text(SCENARIO.format(controller=controller_file))
    record = tmp_path / "run"
    done = subprocess.run([str(executable_path("amb_bringup", "experiment")), "run", str(path), "--record",
                           str(record), "--json"], capture_output=True, text=True, timeout=500)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert set(result["rms_um"]) == {"excited"}
    # The run's bag holds the excitation as published, every sample's once (the recorder publishes
    # x_j for every sample, zero while idle), as the nodes' counters say.
    bag = record / "excited"
    excitation = read_topic(bag, "/amb/excitation")
    by_sample = {int(m.sample): np.asarray(m.excitation) for _, m in excitation}
    samples = [int(m.sample) for _, m in excitation]
    assert len(samples) == len(set(samples)) == result["published"]["/amb/excitation"]
    nonzero = [int(m.sample) for _, m in excitation if np.any(np.asarray(m.excitation) != 0.0)]
    assert nonzero and min(nonzero) >= 1500 and max(nonzero) < 2500, (min(nonzero), max(nonzero))
    # The experiment bag: 0.1 s of samples from 0.15 s on, the same excitation, for `identify bag`.
    exp = read_experiment(record / "excitation" / "excited")
    assert (exp.first, len(exp.y)) == (1500, 1000)
    # exact (tolerance 0): the same float64 messages, one published and recorded twice
    assert all(np.array_equal(by_sample[k], x) for k, x in zip(range(1500, 2500), exp.x)), \
        "the experiment bag's excitation differs from the run bag's"
    # The stabilizer applied it: its LQGi stepped offline on the run bag's sensors and excitation
    # (zero where none was published) gives the recorded currents exactly (the graph reproduces
    # the offline loop to the bit); without the excitation the currents differ from its start on.
    from amb_control.stabilizer import LQGiController
    from amb_bringup.run_metrics import arrays_from_bag

    arrays, _, problems = arrays_from_bag(bag)
    assert not problems, problems
    for applied in (True, False):
        ctrl = LQGiController.from_file(controller_file)
        u = np.array([ctrl.step(arrays.positions[k], by_sample.get(k, np.zeros(4)) if applied else np.zeros(4))
                      for k in range(arrays.n)])
        same = np.all(u == arrays.currents, axis=1)
        if applied:
            assert same.all(), f"currents differ from sample {np.argmin(same)} on"
        else:
            assert same[:1500].all() and not same[1501:].any()
    # The run report skips the excitation record: one run, no problem from it.
    from amb_bringup.run_report import report_run
    report = report_run(record)
    assert list(report.metrics) == ["excited"] and not report.problems, report.problems
