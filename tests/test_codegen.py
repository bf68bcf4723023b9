"""Compiled evaluation (rimless.codegen): same numbers as CasADi's VM, cached, safe fallback."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import textwrap

import casadi as ca
import numpy as np
import pytest

from rimless import codegen
from rimless.codegen import CompiledFunction, compile_functions, find_compiler

needs_cc = pytest.mark.skipif(find_compiler()[0] is None, reason="no C compiler")


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("RIMLESS_CACHE_DIR", str(tmp_path / "cache"))


def _test_function(name: str = "nonlinear") -> ca.Function:
    x = ca.SX.sym("x", 3)
    A = ca.SX.sym("A", 2, 3)
    y = ca.mtimes(A, ca.sin(x)) * ca.exp(-x[0] ** 2) + ca.atan2(x[1], 1 + x[2] ** 2)
    diag = ca.diag(ca.vertcat(ca.cos(x[0]), 0.5 * x[1] ** 3, ca.sqrt(1 + x[2] ** 2)))
    return ca.Function(name, [x, A], [y, diag, ca.dot(x, x)], ["x", "A"], ["y", "D", "s"])


def _vm(fn: ca.Function, *args: np.ndarray) -> list[np.ndarray]:
    return [np.asarray(r.full()).ravel(order="F") for r in fn.call([ca.DM(a) for a in args])]


@needs_cc
def test_compiled_matches_vm_to_1e_12_on_random_inputs():
    fn = _test_function()
    cf = CompiledFunction(fn)
    vm = CompiledFunction(fn, compile=False)
    assert cf.compiled and not vm.compiled
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(200):
        x = rng.normal(size=3) * 2
        A = rng.normal(size=(2, 3))
        want = _vm(fn, x, A)
        for got in (cf(x, A), vm(x, A)):
            for g, w in zip(got, want, strict=True):
                worst = max(worst, float(np.max(np.abs(g - w) / (1 + np.abs(w)))))
    assert worst < 1e-12


@needs_cc
def test_sparse_output_is_densified_column_major():
    fn = _test_function()
    cf = CompiledFunction(fn)
    x = np.array([0.3, -1.2, 2.0])
    D = cf(x, np.ones((2, 3)))[1]
    assert D.shape == (9,)
    want = np.diag([np.cos(0.3), 0.5 * (-1.2) ** 3, np.sqrt(5.0)]).ravel(order="F")
    np.testing.assert_allclose(D, want, rtol=0, atol=1e-15)
    # The off-diagonal entries are structural zeros of the CasADi output.
    assert fn.sparsity_out(1).nnz() == 3


@needs_cc
def test_matrix_input_is_column_major():
    fn = _test_function()
    cf = CompiledFunction(fn)
    x = np.array([0.1, 0.2, 0.3])
    A = np.arange(6.0).reshape(2, 3)
    got_matrix = cf(x, A)[0]
    got_flat = cf.call_into([x, A.ravel(order="F")])[0]
    np.testing.assert_array_equal(got_matrix, got_flat)
    np.testing.assert_allclose(got_matrix, _vm(fn, x, A)[0], rtol=1e-14)


@needs_cc
def test_cache_is_reused_without_recompiling(tmp_path):
    fn = _test_function("cached")
    before = dict(codegen.CACHE_STATS)
    CompiledFunction(fn)
    assert codegen.CACHE_STATS["compiled"] == before["compiled"] + 1
    libs = list((tmp_path / "cache").glob("*.so"))
    assert len(libs) == 1
    mtime = libs[0].stat().st_mtime_ns
    second = CompiledFunction(ca.Function.deserialize(fn.serialize()))
    assert second.compiled
    assert codegen.CACHE_STATS["compiled"] == before["compiled"] + 1
    assert codegen.CACHE_STATS["cache_hits"] == before["cache_hits"] + 1
    assert libs[0].stat().st_mtime_ns == mtime
    assert list((tmp_path / "cache").iterdir()) == libs  # no temporary files left behind


@needs_cc
def test_call_into_returns_internal_buffers_and_call_returns_copies():
    cf = CompiledFunction(_test_function())
    x, A = np.zeros(3), np.zeros(6)
    out1 = cf.call_into([x, A])
    out2 = cf.call_into([x + 1, A + 1])
    assert out1[0] is out2[0]
    copies = cf(x, A)
    cf(x + 2, A)
    assert copies[2][0] == 0.0


@pytest.mark.parametrize("compile", [True, False])
def test_bindings_on_swapped_buffers_iterate_without_copies(compile):
    if compile and find_compiler()[0] is None:
        pytest.skip("no C compiler")
    z = ca.SX.sym("z", 2)
    step = CompiledFunction(ca.Function("halve", [z], [0.5 * z + ca.DM([1.0, 2.0])]),
                            compile=compile)
    a, b = np.array([8.0, 0.0]), np.zeros(2)
    runs = [step.bind([a], [b]), step.bind([b], [a])]
    for k in range(6):
        assert runs[k % 2]() == 0
    np.testing.assert_allclose(a, [2.0 + 6.0 / 64, 4.0 - 4.0 / 64], rtol=1e-15)
    with pytest.raises(ValueError, match="buffer 0"):
        step.bind([np.zeros(3)], [b])


@needs_cc
def test_pickle_round_trip_rebuilds_a_compiled_function():
    cf = CompiledFunction(_test_function())
    clone = pickle.loads(pickle.dumps(cf))
    assert clone.compiled
    x, A = np.array([0.5, 0.1, -0.7]), np.eye(2, 3)
    for a, b in zip(cf(x, A), clone(x, A), strict=True):
        np.testing.assert_array_equal(a, b)


@needs_cc
def test_several_functions_share_one_library(tmp_path):
    x = ca.SX.sym("x", 2)
    f = ca.Function("first", [x], [ca.sin(x)])
    g = ca.Function("second", [x], [ca.sumsqr(x)])
    before = codegen.CACHE_STATS["compiled"]
    cf, cg = compile_functions([f, g])
    assert codegen.CACHE_STATS["compiled"] == before + 1
    assert cf.compiled and cg.compiled
    np.testing.assert_allclose(cf([1.0, 2.0])[0], np.sin([1.0, 2.0]), rtol=1e-15)
    assert cg([1.0, 2.0])[0][0] == pytest.approx(5.0, rel=1e-15)


def test_wrong_argument_size_names_the_argument():
    cf = CompiledFunction(_test_function(), compile=False)
    with pytest.raises(ValueError, match=r"argument 0 \(x\) must have 3 entries"):
        cf(np.zeros(4), np.zeros(6))
    with pytest.raises(TypeError, match="expected 2 arguments"):
        cf(np.zeros(3))


_FALLBACK_SCRIPT = textwrap.dedent("""
    import warnings
    import casadi as ca
    import numpy as np
    from rimless.codegen import CompiledFunction
    x = ca.SX.sym("x", 2)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fs = [CompiledFunction(ca.Function(f"f{i}", [x], [ca.sin(x) * i])) for i in range(3)]
    assert not any(f.compiled for f in fs)
    assert np.allclose(fs[2]([0.5, 1.0])[0], 2 * np.sin([0.5, 1.0]), rtol=1e-15)
    msgs = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    print(len(msgs))
    print(msgs[0] if msgs else "")
""")


@pytest.mark.parametrize(("env", "needle"), [
    ({"RIMLESS_NO_COMPILE": "1"}, "RIMLESS_NO_COMPILE"),
    ({"CC": "/nonexistent/bin/mycc"}, "/nonexistent/bin/mycc"),
])
def test_fallback_to_vm_warns_exactly_once_per_process(env, needle, tmp_path):
    full_env = {k: v for k, v in os.environ.items() if k not in ("CC", "RIMLESS_NO_COMPILE")}
    full_env.update(RIMLESS_CACHE_DIR=str(tmp_path / "c"), **env)
    proc = subprocess.run([sys.executable, "-c", _FALLBACK_SCRIPT], env=full_env,
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    count, message = proc.stdout.strip().splitlines()
    assert count == "1"
    assert needle in message
