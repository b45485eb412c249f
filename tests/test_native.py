"""Native kernels (safe_envs/native.py): numba's machine code computes the CPython source's doubles."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from safe_envs.native import NATIVE_ENV, compile_kernel, kernel_source

pytest.importorskip("numba")

SOURCE = textwrap.dedent(
    """
    def kernel(t, x, out):
        x0, x1, x2 = x[0], x[1], x[2]
        s = math.sin(x0) ** 2 + x1 ** 3 - abs(x2) ** 0.5
        c = math.cos(x1) * math.tanh(x2) / (1.0 + x0 * x0)
        e = math.exp(-abs(x0)) - math.atan2(x1, x2) + math.tan(x2) * t
        m = max(s, c) - min(e, x0, x1)
        out[0] = s
        out[1] = c
        out[2] = e
        out[3] = m
        return (s - c * e, m if isfinite(m) else 0.0)
    """
)


def _python(source: str, name: str):
    namespace = {"math": math, "isfinite": math.isfinite}
    exec(source, namespace)
    return namespace[name]


def _bits(values) -> list[int]:
    return np.asarray(values, dtype=float).view(np.int64).tolist()


def test_kernel_computes_the_cpython_doubles(tmp_path, monkeypatch):
    monkeypatch.setenv("SAFE_ENVS_CACHE_DIR", str(tmp_path))
    kernel = compile_kernel(SOURCE, "kernel", "UniTuple(float64, 2)(float64, float64[::1], float64[::1])")
    assert callable(kernel), kernel
    python = _python(SOURCE, "kernel")
    rng = np.random.default_rng(7)
    for scale in (1e-3, 1.0, 30.0, 1e3):
        for _ in range(500):
            x = rng.normal(size=3) * scale
            t = float(rng.normal())
            out_py, out_nb = np.empty(4), np.empty(4)
            assert _bits(python(t, x, out_py)) == _bits(kernel(t, x, out_nb))
            assert _bits(out_py) == _bits(out_nb)


@pytest.mark.parametrize("a, b", [(math.nan, 1.0), (1.0, math.nan), (-0.0, 0.0), (0.0, -0.0), (2.0, 1.0)])
def test_min_max_keep_the_builtins_argument_order(a, b, tmp_path, monkeypatch):
    monkeypatch.setenv("SAFE_ENVS_CACHE_DIR", str(tmp_path))
    source = "def k(a, b):\n    return (max(a, b), min(a, b))\n"
    kernel = compile_kernel(source, "k", "UniTuple(float64, 2)(float64, float64)")
    assert _bits(kernel(a, b)) == _bits((max(a, b), min(a, b)))


def test_power_calls_the_c_library_not_a_multiplication():
    module = kernel_source("def k(a):\n    return a ** 2 * (a + 1.0) ** a\n", "k")
    body = module.split("def k(a):")[1]
    assert "**" not in body and body.count("_pow(") == 2


def test_a_bound_python_object_is_refused():
    assert "model_evaluate" in compile_kernel("def k(x):\n    return model_evaluate(x)\n", "k", "float64(float64)")


def test_what_numba_cannot_type_is_a_reason_not_an_error(tmp_path, monkeypatch):
    monkeypatch.setenv("SAFE_ENVS_CACHE_DIR", str(tmp_path))
    reason = compile_kernel("def k(x):\n    return x.tolist()\n", "k", "float64(float64)")
    assert isinstance(reason, str) and reason.startswith("numba could not compile it")


def test_turned_off_by_the_environment(monkeypatch):
    monkeypatch.setenv(NATIVE_ENV, "0")
    assert "turned off" in compile_kernel("def k(x):\n    return x\n", "k", "float64(float64)")


def test_a_second_process_loads_the_machine_code_from_the_cache(tmp_path):
    script = textwrap.dedent(
        f"""
        from safe_envs.native import compile_kernel
        k = compile_kernel({SOURCE!r}, "kernel", "UniTuple(float64, 2)(float64, float64[::1], float64[::1])")
        print(sum(k.stats.cache_hits.values()), sum(k.stats.cache_misses.values()))
        """
    )
    env = {**os.environ, "SAFE_ENVS_CACHE_DIR": str(tmp_path)}
    runs = [subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True).stdout.split() for _ in range(2)]
    assert runs == [["0", "1"], ["1", "0"]]
