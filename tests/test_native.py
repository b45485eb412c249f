"""Native kernels (safe_envs/native.py): numba's machine code computes the CPython source's doubles."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from safe_envs import native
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


def test_a_kernel_calls_the_numba_functions_it_imports(tmp_path, monkeypatch):
    """``imports`` names compiled functions a kernel may call (the one-call filter step's DAQP solve and
    clock); a name not imported stays a foreign name; the imported modules' source is part of the cache
    key (numba's cache of the kernel holds their machine code and does not check their files)."""
    monkeypatch.setenv("SAFE_ENVS_CACHE_DIR", str(tmp_path))
    from wrappers.qp import _daqp_kernels

    source = "def k(x):\n    before = now()\n    return (now() - before) * 0.0 + x * 2.0\n"
    imports = {"now": "wrappers.qp._daqp_kernels:monotonic_ns"}
    assert "from wrappers.qp._daqp_kernels import monotonic_ns as now" in kernel_source(source, "k", imports)
    kernel = compile_kernel(source, "k", "float64(float64)", imports)
    assert callable(kernel), kernel
    assert kernel(1.5) == 3.0
    assert "now" in compile_kernel(source, "k", "float64(float64)")
    written = sorted(p.name for p in tmp_path.glob("*.py"))
    monkeypatch.setattr(native, "_imported_sources", lambda targets: "another version of the module")
    assert callable(compile_kernel(source, "k", "float64(float64)", imports))
    assert len(sorted(p.name for p in tmp_path.glob("*.py"))) == len(written) + 1
    assert callable(_daqp_kernels.monotonic_ns)


def test_a_process_waits_for_the_one_compiling_and_loads_its_machine_code(tmp_path):
    """While one process holds a kernel's compile lock (compiling it), another building the same kernel
    waits; when the first lets go with the machine code in numba's cache, the second loads it (a cache
    hit, no compile of its own)."""
    import fcntl
    import shutil

    script = textwrap.dedent(
        """
        from safe_envs.native import compile_kernel
        kernel = compile_kernel("def k(x):\\n    return x * 3.0 + 1.0\\n", "k", "float64(float64)")
        print(kernel(2.0), sum(kernel.stats.cache_hits.values()), sum(kernel.stats.cache_misses.values()))
        """
    )
    env = {**os.environ, "SAFE_ENVS_CACHE_DIR": str(tmp_path), "PYTHONPATH": os.pathsep.join(sys.path)}
    first = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    assert first.stdout.split() == ["7.0", "0", "1"]  # compiled (a miss) into the empty cache
    (lock_path,) = tmp_path.glob("*.lock")
    machine_code = tmp_path / "__pycache__"
    saved = tmp_path / "saved"
    shutil.move(machine_code, saved)  # as if the lock's holder had not finished compiling yet
    with open(lock_path, "a") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        waiting = subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.PIPE, text=True)
        with pytest.raises(subprocess.TimeoutExpired):
            waiting.wait(timeout=6)  # the first run took ≈ 1–2 s: it is waiting for the lock
        shutil.move(saved, machine_code)  # the holder's machine code lands in the cache
        fcntl.flock(held, fcntl.LOCK_UN)
    out, _ = waiting.communicate(timeout=120)
    assert out.split() == ["7.0", "1", "0"]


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
