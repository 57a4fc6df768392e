"""Controller swaps on the graph (issue #7): driver, stabilizer and add-on in lockstep while a probe
asks for changes through the rcl parameter services, as `ros2 param set` and the fault monitor do.

Every malformed or unsafe request is refused with a reason naming the parameter and nothing else
changes (parameter values, the running design, the loop); accepted ones are reported on /amb/switch
("accepted", then "applied" at the sample boundary) with what changed, when and why; the stabilizer
refuses a swap while the add-on runs and the add-on refuses a design made for another LQGi; both
nodes report their health on /diagnostics."""

from __future__ import annotations

from dataclasses import replace

import pytest

from amb_msgs.msg import CoilCurrents, ControllerSwitch, ReferenceCorrection
from diagnostic_msgs.msg import DiagnosticArray
from amb_control.cli.design import design_from_file
from amb_control.controller_file import load_controller, save_controller
from amb_control.errors import ControllerFileError
from amb_control.lqgi import LQGiDesignParams, design_lqgi, save_design
from amb_control.stabilizer import file_sha256, lqgi_controller_matrices
from amb_driver.framework.node_processes import NodeGraph, NodeProcess
from amb_driver.framework.diagnostics import DIAGNOSTICS_QOS, OK
from amb_driver.framework.qos import EVENT_QOS, MONITOR_QOS
from amb_driver.framework.wire import sample_of, unpack_correction
from amb_ident.model_file import read_npz, write_npz
from graph_probe import GraphProbe
from lqgi_test_plants import not_robust_reason, toy_amb_plant

pytestmark = pytest.mark.ros

# Wall-time watchdogs widened as `experiment` does for a graph with side channels: a parameter call
# pauses the node that answers it, and a loaded 2-core machine pauses processes for seconds.
TIMEOUTS = {"driver": 10.0, "stabilizer": 5.0, "addon": 2.5}
SHADOW = 200  # stabilizer shadow_samples: 20 ms, many observer time constants of a 50 Hz LQGi
SWITCH_PARAMETERS = {"amb_addon": {"mode", "design_file"}, "amb_stabilizer": {"controller_file"}}


class GraphWatch:
    """The probe's view of the graph: corrections and currents by sample, switch events, diagnostics."""

    def __init__(self, name: str) -> None:
        self.probe = GraphProbe(name)
        self.corrections: dict[int, str] = {}  # sample -> add-on mode that produced it
        self.currents: set[int] = set()
        self.repeated = 0                       # corrections or commands seen twice
        self.events: list[ControllerSwitch] = []
        self.status: dict[str, object] = {}    # hardware_id -> latest DiagnosticStatus
        node = self.probe.node
        node.create_subscription(ReferenceCorrection, "/amb/addon/correction", self._on_correction, MONITOR_QOS,
                                 raw=True)
        node.create_subscription(CoilCurrents, "/amb/currents", self._on_currents, MONITOR_QOS, raw=True)
        node.create_subscription(ControllerSwitch, "/amb/switch", self.events.append, EVENT_QOS)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, DIAGNOSTICS_QOS)

    def _on_correction(self, raw: bytes) -> None:
        sample, _, controller = unpack_correction(raw)
        self.repeated += sample in self.corrections
        self.corrections[sample] = controller

    def _on_currents(self, raw: bytes) -> None:
        sample = sample_of(raw)
        self.repeated += sample in self.currents
        self.currents.add(sample)

    def _on_diagnostics(self, m: DiagnosticArray) -> None:
        for s in m.status:
            self.status[s.hardware_id] = s

    def of(self, node: str, event: str | None = None) -> list[ControllerSwitch]:
        return [e for e in self.events if e.node == node and (event is None or e.event == event)]

    def wait_for(self, done, what: str, graph: NodeGraph, timeout_s: float = 60.0) -> None:
        """Spin until ``done()`` (evaluated once per spin), failing if it times out or a node exits."""
        met = [False]

        def finished() -> bool:
            met[0] = met[0] or bool(done())
            return met[0] or not all(n.running() for n in graph.nodes)

        self.probe.spin_until(finished, timeout_s)
        graph.check_alive()
        assert met[0], f"timed out waiting for {what}"

    def loop_advances(self, samples: dict | set, after: int, graph: NodeGraph, n: int = 300) -> None:
        """The loop is still running: the probe (which may trail the loop by thousands of samples)
        receives samples up to ``n`` past sample ``after``."""
        self.wait_for(lambda: samples and max(samples) >= after + n, f"samples up to {after + n}", graph)

    def last_sample(self, node: str) -> int:
        """The latest sample any of ``node``'s events names."""
        return max(e.sample for e in self.of(node))

    def values(self, status) -> dict[str, str]:
        return {kv.key: kv.value for kv in status.values}


def _refused(watch: GraphWatch, node: str, values: dict, fragment: str, names: list[str], graph: NodeGraph) -> str:
    """Set ``values`` on ``node`` and check the refusal: reason naming the parameter, parameter values as
    they were, a "rejected" event with that reason for a switch request; returns the reason."""
    probe = watch.probe
    before = probe.get_parameters(node, names)
    rejected = len(watch.of(node, "rejected"))
    (result,) = probe.set_parameters(node, values, atomically=True)
    assert not result.successful and fragment in result.reason, (values, result.reason)
    assert probe.get_parameters(node, names) == before, values
    if SWITCH_PARAMETERS[node] & set(values):
        watch.wait_for(lambda: len(watch.of(node, "rejected")) > rejected, f"the rejected event of {values}", graph)
        assert watch.of(node, "rejected")[-1].reason == result.reason
    return result.reason


def _corrupt_copies(design, tmp_path, edit_figure) -> tuple:
    """A truncated copy of a design file and one with a recorded figure changed (arrays untouched)."""
    truncated = tmp_path / f"truncated_{design.name}"
    truncated.write_bytes(design.read_bytes()[: design.stat().st_size // 2])
    arrays, meta = read_npz(design, ControllerFileError)
    edit_figure(meta)
    return truncated, write_npz(tmp_path / f"edited_{design.name}", arrays, meta)


def _graph(addon_file, stabilizer: dict, addon: dict, tmp_path) -> NodeGraph:
    common = {"use_sim_time": True}
    return NodeGraph([
        NodeProcess("amb_driver", "amb_driver_node", {"wait_for_subscribers": 2,
                                                      "command_timeout_s": TIMEOUTS["driver"]}),
        NodeProcess("amb_control", "amb_stabilizer_node", {
            "controller_file": str(addon_file["controller"]), "correction_lockstep": True,
            "input_timeout_s": TIMEOUTS["stabilizer"], **common, **stabilizer}),
        NodeProcess("amb_control", "amb_addon_node", {"design_file": str(addon_file["path"]),
                                                      "input_timeout_s": TIMEOUTS["addon"], **common, **addon}),
    ], log_dir=tmp_path / "logs")


def test_addon_refuses_malformed_and_unsafe_changes_and_reports_its_switches(addon_file, commissioning_addon_file,
                                                                            tmp_path):
    design = addon_file["path"]
    truncated, edited = _corrupt_copies(design, tmp_path, lambda m: m["models"]["repetitive"].update(robust_peak=0.2))
    fig = commissioning_addon_file["figures"]
    names = ["mode", "design_file", "input_timeout_s"]
    watch = GraphWatch("test_swap_addon_probe")
    try:
        with _graph(addon_file, {}, {"mode": "repetitive"}, tmp_path) as graph:
            watch.wait_for(lambda: len(watch.corrections) > 500 and watch.of("amb_addon", "started")
                           and watch.of("amb_stabilizer", "started"), "the loop and both started events", graph)
            (started,) = watch.of("amb_addon", "started")
            assert started.active == f"repetitive from {design}" and started.active_sha256 == file_sha256(design)
            cases = [
                ({"mode": 5}, "mode: got 5 (int); accepted: one of 'off', 'adaptive_im', 'afc', 'decoupling', "
                              "'peak', 'phase_comp', 'repetitive', 'rhac'"),
                ({"input_timeout_s": -1.0}, "input_timeout_s: got -1.0; accepted: a number in [0.001, 60]"),
                ({"mode": "lms"}, "mode: got 'lms'"),
                ({"design_file": str(tmp_path / "missing.npz")}, f"design_file: {str(tmp_path / 'missing.npz')!r} "
                                                                 "does not exist"),
                ({"design_file": str(truncated)}, f"design_file: {truncated}: not a readable .npz archive"),
                ({"design_file": str(edited)}, f"design_file: {edited}: the arrays and recorded figures do not "
                                               "match the checksum written with them (file edited or damaged)"),
                ({"design_file": str(commissioning_addon_file["path"]), "change_reason": "test: unsafe"},
                 f"design_file: {commissioning_addon_file['path']}: the repetitive design is not robust against "
                 f"W_r (eq. 3.8): robust peak {fig['robust_peak']:.3g} at {fig['robust_peak_hz']:.4g} Hz, "
                 "must be below 1"),
            ]
            for values, fragment in cases:
                _refused(watch, "amb_addon", values, fragment, names, graph)
            watch.loop_advances(watch.corrections, watch.last_sample("amb_addon"), graph)
            assert set(watch.corrections.values()) == {"repetitive"}  # the old design ran on throughout
            assert not watch.of("amb_addon", "applied")

            # accepted: at the next sample boundary, reported with what, when and why
            reason = "test: peak filter for the spin harmonics"
            (res,) = watch.probe.set_parameters("amb_addon", {"mode": "peak", "change_reason": reason}, atomically=True)
            assert res.successful, res.reason
            watch.wait_for(lambda: watch.of("amb_addon", "applied"), "the applied event", graph)
            (res,) = watch.probe.set_parameters("amb_addon", {"mode": "phase_comp"})
            assert res.successful, res.reason
            watch.wait_for(lambda: len(watch.of("amb_addon", "applied")) == 2, "the second applied event", graph)
            watch.loop_advances(watch.corrections, watch.last_sample("amb_addon"), graph)
            # Reports come once a second from each node: wait for ones sent after the switches and
            # after the loop's first 1000 samples (a loaded machine runs the loop slowly).
            watch.wait_for(lambda: {"amb_addon", "amb_stabilizer"} <= set(watch.status)
                           and watch.values(watch.status["amb_addon"]).get("switches_applied") == "2"
                           and int(watch.values(watch.status["amb_addon"]).get("samples_processed", 0)) > 1000
                           and int(watch.values(watch.status["amb_stabilizer"]).get("samples_answered", 0)) > 1000,
                           "diagnostics after the switches", graph, timeout_s=20.0)
    finally:
        watch.probe.close()

    accepted, applied = watch.of("amb_addon", "accepted"), watch.of("amb_addon", "applied")
    assert [list(e.parameters) for e in accepted] == [["mode"], ["mode"]]
    assert [(list(e.old_values), list(e.new_values)) for e in accepted] == \
        [(["repetitive"], ["peak"]), (["peak"], ["phase_comp"])]
    assert [e.reason for e in accepted] == [e.reason for e in applied] == [reason, "parameter request"]
    assert accepted[0].active == f"repetitive from {design}"  # accepted: the old one still runs
    assert [e.active for e in applied] == [f"peak from {design}", f"phase_comp from {design}"]
    assert all(e.active_sha256 == file_sha256(design) for e in applied)
    # `sample` of "applied" is the first correction from the new mode, exactly (sample indices are
    # integers; the stamp is that sample's time to the nanosecond it is rounded to); none lost or repeated
    samples = sorted(watch.corrections)
    assert samples == list(range(samples[0], samples[-1] + 1)) and watch.repeated == 0
    for event, mode in zip(applied, ("peak", "phase_comp")):
        assert event.sample == min(k for k, c in watch.corrections.items() if c == mode)
        assert watch.corrections[event.sample - 1] != mode
        assert event.header.stamp.sec + 1e-9 * event.header.stamp.nanosec == pytest.approx(event.sample * 1e-4,
                                                                                           abs=1e-9)
    assert applied[0].sample > accepted[0].sample  # accepted reports the last sample processed before
    addon, stabilizer = watch.status["amb_addon"], watch.status["amb_stabilizer"]
    assert (addon.hardware_id, stabilizer.hardware_id) == ("amb_addon", "amb_stabilizer")
    assert addon.name.startswith("amb_addon:") and stabilizer.name.startswith("amb_stabilizer:")
    a = watch.values(addon)
    assert (a["switches_applied"], a["switches_rejected"], a["refused_parameter_changes"]) == ("2", "6", "7")
    assert a["mode"] == "phase_comp" and int(a["samples_processed"]) > 1000 and a["refused_inputs"] == "0"
    assert a["stabilizer_pairing"] == "paired" and addon.level == bytes([OK])
    s = watch.values(stabilizer)
    assert s["controller_file"] == str(addon_file["controller"]) and s["switches_applied"] == "0"
    assert int(s["samples_answered"]) > 1000 and s["shadowing"] == "false"


@pytest.fixture(scope="module")
def stabilizer_files(controller_file, tmp_path_factory):
    """Controller files for the stabilizer swaps, each written by the normal writer: the commissioning
    LQGi's design without input weighting (robust peak about 5.8 against W_r, fig. 2.29), the
    commissioning LQGi with K of the wrong sign (unstable with its nominal model) and the toy LQGi
    of lqgi_test_plants (stable, but no W_r to check robustness against)."""
    d = tmp_path_factory.mktemp("stabilizer_files")
    design_from_file(controller_file.with_name("model.npz"), d / "unweighted.npz",
                     LQGiDesignParams().without_weighting())
    cf = load_controller(controller_file)
    Ac, Bc, Cc = lqgi_controller_matrices(cf.plant, cf.weighting, -cf.K, cf.L)
    save_controller(d / "unstable.npz", replace(cf, Ac=Ac, Bc=Bc, Cc=Cc, K=-cf.K))
    save_design(d / "toy.npz", design_lqgi(toy_amb_plant(), LQGiDesignParams(position_weight=1e-3)))
    return d


def test_stabilizer_refuses_unsafe_swaps_and_swaps_once_the_addon_is_off(addon_file, controller_file,
                                                                          stabilizer_files, tmp_path):
    live = addon_file["controller"]
    truncated, edited = _corrupt_copies(live, tmp_path, lambda m: m["design_figures"].update(robust_peak=0.1))
    names = ["controller_file", "shadow_samples"]
    watch = GraphWatch("test_swap_stabilizer_probe")
    try:
        with _graph(addon_file, {"shadow_samples": SHADOW}, {"mode": "peak"}, tmp_path) as graph:
            watch.wait_for(lambda: len(watch.currents) > 500 and watch.of("amb_addon", "started")
                           and watch.of("amb_stabilizer", "started"), "the loop and both started events", graph)
            (started,) = watch.of("amb_stabilizer", "started")
            assert started.active == str(live) and started.active_sha256 == file_sha256(live)
            d = stabilizer_files
            cases = [
                ({"controller_file": 5}, "controller_file: got 5 (int); accepted: a string"),
                ({"shadow_samples": 0}, "shadow_samples: got 0; accepted: an integer in [1, 1000000]"),
                ({"mode": "lqgi"}, "undeclared parameter"),  # the stabilizer has no mode: rclpy says so
                ({"controller_file": str(tmp_path / "missing.npz")},
                 f"controller_file: {str(tmp_path / 'missing.npz')!r} does not exist"),
                ({"controller_file": str(truncated)}, f"controller_file: {truncated}: not a readable .npz archive"),
                ({"controller_file": str(edited)}, f"controller_file: {edited}: the arrays and the recorded robust "
                                                   "peak do not match the checksum written with them (file edited "
                                                   "or damaged)"),
                ({"controller_file": str(d / "unweighted.npz")},
                 f"controller_file: {d / 'unweighted.npz'}: {not_robust_reason(d / 'unweighted.npz')}"),
                ({"controller_file": str(d / "unstable.npz")},
                 f"controller_file: {d / 'unstable.npz'}: the controller does not stabilize its nominal model"),
                ({"controller_file": str(d / "toy.npz")}, f"controller_file: {d / 'toy.npz'}: holds no W_r"),
                # a safe controller, refused while the add-on runs: it was designed for the live LQGi
                ({"controller_file": str(controller_file), "change_reason": "test: too early"},
                 "controller_file: the add-on (mode peak) was designed for the live LQGi; switch it off "
                 "(ros2 param set /amb_addon mode off) before swapping the stabilizer"),
            ]
            for values, fragment in cases:
                _refused(watch, "amb_stabilizer", values, fragment, names, graph)
            watch.loop_advances(watch.currents, watch.last_sample("amb_stabilizer"), graph)
            assert not watch.of("amb_stabilizer", "applied") and not watch.of("amb_stabilizer", "accepted")

            # the add-on off first; the stabilizer judges it by the corrections it has answered with
            (res,) = watch.probe.set_parameters("amb_addon", {"mode": "off", "change_reason": "test: swap next"},
                                                atomically=True)
            assert res.successful, res.reason
            watch.wait_for(lambda: watch.of("amb_addon", "applied"), "the add-on's applied event", graph)
            off = watch.of("amb_addon", "applied")[0].sample

            def stabilizer_sees_the_addon_off() -> bool:  # its own judgement, in its diagnostics
                status = watch.status.get("amb_stabilizer")
                v = watch.values(status) if status else {}
                return v.get("addon_active") == "off" and int(v.get("last_sample", -1)) >= off

            watch.wait_for(stabilizer_sees_the_addon_off, "the stabilizer seeing the add-on off", graph, 10.0)
            reason = "test: the commissioning LQGi"
            (res,) = watch.probe.set_parameters("amb_stabilizer", {"controller_file": str(controller_file),
                                                                   "change_reason": reason}, atomically=True)
            assert res.successful, res.reason
            watch.wait_for(lambda: watch.of("amb_stabilizer", "applied"), "the stabilizer's applied event", graph)

            # the add-on's designs were made for the LQGi that no longer runs: refused (once the add-on
            # has heard the applied event; until then it refuses because the stabilizer is shadowing)
            pairing = (f"design_file: {addon_file['path']}: designed for controller {file_sha256(live)[:12]}, "
                       f"the stabilizer runs {file_sha256(controller_file)[:12]} ({controller_file})")
            reasons = []

            def refused_for_pairing() -> bool:
                (r,) = watch.probe.set_parameters("amb_addon", {"mode": "peak"})
                assert not r.successful, "the add-on went live on an LQGi it was not designed for"
                reasons.append(r.reason)
                return pairing in r.reason

            watch.wait_for(refused_for_pairing, "the pairing refusal", graph, timeout_s=20.0)
            assert all("is shadowing" in r or pairing in r for r in reasons), reasons
            watch.loop_advances(watch.currents, max(watch.last_sample("amb_addon"),
                                                    watch.last_sample("amb_stabilizer")), graph)
            watch.wait_for(lambda: "amb_stabilizer" in watch.status and
                           watch.values(watch.status["amb_stabilizer"]).get("switches_applied") == "1"
                           and int(watch.values(watch.status["amb_stabilizer"]).get("samples_answered", 0)) > 1000,
                           "the stabilizer's diagnostics after the swap", graph, timeout_s=20.0)
    finally:
        watch.probe.close()

    (accepted,), (applied,) = watch.of("amb_stabilizer", "accepted"), watch.of("amb_stabilizer", "applied")
    for e in (accepted, applied):
        assert (list(e.parameters), list(e.old_values), list(e.new_values), e.reason) == \
            (["controller_file"], [str(live)], [str(controller_file)], reason)
    assert accepted.active == str(live) and applied.active == str(controller_file)
    assert applied.active_sha256 == file_sha256(controller_file)
    # shadowed for exactly SHADOW samples after the last one answered before the request (exact: the
    # parameter callback and the samples run on one executor, so none is answered in between)
    assert applied.sample == accepted.sample + SHADOW + 1
    samples = sorted(watch.currents)
    assert samples == list(range(samples[0], samples[-1] + 1)) and watch.repeated == 0
    rejected = watch.of("amb_stabilizer", "rejected")
    assert len(rejected) == 8 and all(e.active == str(live) for e in rejected)
    s = watch.values(watch.status["amb_stabilizer"])
    assert (s["switches_applied"], s["switches_rejected"], s["refused_parameter_changes"]) == ("1", "8", "9")
    assert s["controller_file"] == str(controller_file) and s["shadowing"] == "false"
    assert s["addon_active"] == "off" and int(s["samples_answered"]) > 1000


def test_unsafe_designs_are_refused_at_start_up_too(commissioning_addon_file, stabilizer_files, tmp_path):
    """The same checks before the first sample: a node asked to start with a design that must not go
    live exits with code 2 and the reason (run_node), and never publishes a command or correction."""
    addon = NodeProcess("amb_control", "amb_addon_node", {
        "mode": "repetitive", "design_file": str(commissioning_addon_file["path"])}, log_dir=tmp_path)
    stabilizer = NodeProcess("amb_control", "amb_stabilizer_node", {
        "controller_file": str(stabilizer_files / "unweighted.npz")}, log_dir=tmp_path)
    try:
        addon.start()
        stabilizer.start()
        assert addon.wait(60) == 2 and stabilizer.wait(60) == 2, addon.log_text() + stabilizer.log_text()
    finally:
        addon.stop()
        stabilizer.stop()
    assert "the repetitive design is not robust against W_r (eq. 3.8)" in addon.log_text()
    assert not_robust_reason(stabilizer_files / "unweighted.npz") in stabilizer.log_text()
