"""Model files (amb_ident.model_file) and controller design files (amb_control.controller_file): round trips and rejections."""

from __future__ import annotations

import json

import control
import numpy as np
import pytest

from amb_control.errors import ControllerFileError
from amb_ident.errors import ModelFileError
from amb_control.lqgi import LQGiDesignParams, design_lqgi, save_design
from amb_control.stabilizer import load_controller_checked
from amb_control.controller_file import load_controller
from amb_ident.model_file import load_model, save_model
from lqgi_test_plants import TS, toy_amb_plant


def _model_parts(n=6, seed=0):
    np.random.seed(seed)
    P = control.drss(n, 4, 4, dt=TS)
    P = control.ss(P.A, P.B, P.C, np.zeros((4, 4)), TS)
    rng = np.random.default_rng(seed)
    Bw, Cw = rng.standard_normal((n, 2)), rng.standard_normal((2, n))
    Wr = control.ss(np.diag([0.5] * 4), np.eye(4), 0.1 * np.eye(4), 0.2 * np.eye(4), TS)
    return P, Bw, Cw, Wr


def test_model_round_trip_is_exact(tmp_path):
    # npz stores float64 verbatim: equality is exact.
    P, Bw, Cw, Wr = _model_parts()
    path = save_model(tmp_path / "m.npz", P, tip_input=Bw, tip_output=Cw, error_bound=Wr,
                      provenance={"source": "test"})
    m = load_model(path, expected_Ts=TS)
    for k in "ABCD":
        np.testing.assert_array_equal(getattr(m.plant, k), getattr(P, k))
    np.testing.assert_array_equal(m.tip_input, Bw)
    np.testing.assert_array_equal(m.tip_output, Cw)
    np.testing.assert_array_equal(m.error_bound.A, Wr.A)
    assert m.Ts == TS
    assert m.metadata["format_version"] == 1
    assert m.metadata["provenance"] == {"source": "test"}
    assert m.metadata["inputs"] == ["i_V13", "i_W13", "i_V24", "i_W24"]


def _rewrite(path, **changes):
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays.pop("metadata")))
    meta_changes = changes.pop("metadata", {})
    meta.update(meta_changes)
    for k, v in changes.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v
    np.savez(path, metadata=np.array(json.dumps(meta)), **arrays)


@pytest.mark.parametrize(
    "change, fragment",
    [
        ({"B": np.zeros((6, 3))}, "'B' has shape"),
        ({"C": None}, "'C' is missing"),
        ({"Ts": np.array(2e-4)}, "differs from metadata"),
        ({"A": np.full((6, 6), np.nan)}, "NaN"),
        ({"metadata": {"format_version": 99}}, "format_version"),
        ({"metadata": {"kind": "lqgi"}}, "'kind'"),
        ({"Wr_A": np.diag([1.5] * 4)}, "stable"),
        ({"Wr_D": None}, "needs all of"),
        ({"Bw": np.zeros((5, 2))}, "'Bw' has shape"),
    ],
)
def test_invalid_model_files_are_rejected_with_the_field(tmp_path, change, fragment):
    P, Bw, Cw, Wr = _model_parts()
    path = save_model(tmp_path / "m.npz", P, tip_input=Bw, tip_output=Cw, error_bound=Wr)
    _rewrite(path, **change)
    with pytest.raises(ModelFileError, match=fragment):
        load_model(path)


def test_model_file_other_failures(tmp_path):
    P, *_ = _model_parts()
    path = save_model(tmp_path / "m.npz", P)
    with pytest.raises(ModelFileError, match="expected"):
        load_model(path, expected_Ts=1e-3)
    with pytest.raises(ModelFileError, match="no such file"):
        load_model(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ModelFileError, match="not a readable"):
        load_model(tmp_path / "junk.npz")
    # object arrays would need pickle, which is refused
    np.savez(tmp_path / "pickled.npz", metadata=np.array([{"a": 1}], dtype=object), A=np.eye(2))
    with pytest.raises(ModelFileError):
        load_model(tmp_path / "pickled.npz")
    with pytest.raises(ModelFileError, match="'B' has shape"):
        save_model(tmp_path / "bad.npz", control.drss(3, 4, 3, dt=TS))


@pytest.fixture(scope="module")
def toy_design():
    return design_lqgi(toy_amb_plant(), LQGiDesignParams(position_weight=1e-3))


def test_controller_round_trip_and_checks(tmp_path, toy_design):
    path = save_design(tmp_path / "c.npz", toy_design, {"provenance": {"model": "toy"}})
    cf = load_controller_checked(path, expected_Ts=TS)
    ref = toy_design.to_controller_file()
    np.testing.assert_array_equal(cf.Ac, ref.Ac)
    np.testing.assert_array_equal(cf.K, toy_design.K)
    assert (cf.n_plant, cf.n_integrator, cf.n_weight) == toy_design.sizes
    assert cf.metadata["kind"] == "lqgi"
    assert cf.metadata["design_params"]["position_weight"] == 1e-3
    np.testing.assert_array_equal(cf.current_limit_a, np.full(4, toy_design.params.current_limit_a))


@pytest.mark.parametrize(
    "mutate, fragment",
    [
        (lambda a: {"Ac": a["Ac"] * 1.001}, "not eq. 2.33"),
        (lambda a: {"Cc": a["Cc"] * 2}, "'Cc' must equal -K"),
        (lambda a: {"current_limit_a": np.array([1.0, 1.0, -1.0, 1.0])}, "current_limit_a"),
        (lambda a: {"Bc": a["Bc"][:, :7]}, "'Bc' has shape"),
        (lambda a: {"Dc": np.ones_like(a["Dc"])}, "'Dc' must be zero"),
        (lambda a: {"metadata": {"state_partition": {"plant": 3}}}, "state_partition"),
        (lambda a: {"Ts": np.array(1e-3), "metadata": {"sample_time_s": 1e-3}}, "expected"),
    ],
)
def test_invalid_controller_files_are_rejected(tmp_path, toy_design, mutate, fragment):
    path = save_design(tmp_path / "c.npz", toy_design)
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    _rewrite(path, **mutate(arrays))
    with pytest.raises(ControllerFileError, match=fragment):
        load_controller_checked(path, expected_Ts=TS)


def test_controller_that_does_not_stabilize_its_nominal_model_is_rejected(tmp_path, toy_design):
    # Consistent file (Ac rebuilt from K, L) but with K of the wrong sign: structurally valid,
    # unstable in closed loop; the checked loader must say so.
    path = save_design(tmp_path / "c.npz", toy_design)
    cf = load_controller(path)
    from amb_control.stabilizer import lqgi_controller_matrices

    K = -cf.K
    Ac, Bc, Cc = lqgi_controller_matrices(cf.plant, cf.weighting, K, cf.L)
    _rewrite(path, K=K, Ac=Ac, Cc=Cc)
    load_controller(path)  # structurally fine
    with pytest.raises(ControllerFileError, match="does not stabilize"):
        load_controller_checked(path)
