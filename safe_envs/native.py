"""Native kernels: generated float source compiled to machine code by numba (the optional extra ``fast``).

The compiled filter steps (:mod:`wrappers.compiled_step`, :mod:`wrappers.fused_float_step`) write a
filter's arithmetic out as Python source on floats. CPython spends 50–100 ns on each float operation,
so a step of many rows (the highway's ten collision rows, the intersection's pair rows) is dominated
by that arithmetic. :func:`compile_kernel` compiles such source with numba instead, keeping every
double the CPython function computes:

* numba without ``fastmath`` keeps IEEE 754 order and rounding (no reassociation, no fused
  multiply-add), and its ``math.sin``, ``cos``, ``tan``, ``tanh``, ``exp``, ``atan2`` call the same C
  library as CPython's ``math``;
* ``a ** b`` is CPython's ``pow()`` of the C library, but numba computes an integer power by
  multiplication and LLVM rewrites ``pow(x, 2.0)`` as ``x * x``, which differ from the C library's
  ``pow`` in the last bit for some x. The kernel calls the C library's ``pow`` under a name LLVM does
  not know (``safe_envs_pow``), so no rewrite applies;
* the builtins ``min(a, b)`` / ``max(a, b)`` become the branches CPython's builtins take (the first
  argument unless the second compares smaller / greater), since numba's propagate NaN;
* division by zero raises ``ZeroDivisionError`` as in CPython (numba's default ``error_model``).

Where CPython raises on a float operation the kernel may not: ``x ** y`` that overflows gives inf
(CPython raises ``OverflowError``), which the steps' finiteness checks then reject. The tests check
the kernels against their CPython functions bit for bit.

Compiling takes seconds for a large step, so each kernel's source is written once, content-addressed,
to a cache folder (``$SAFE_ENVS_CACHE_DIR``, else ``$XDG_CACHE_HOME/safe-envs/native``, else
``~/.cache/safe-envs/native``) and compiled with numba's on-disk cache: a later process, such as a
study's worker, loads the machine code instead of compiling it; processes building the same kernel at
once take turns on a lock file beside it, so one compiles and the others load. A kernel may call
numba functions it names in ``imports`` (:func:`compile_kernel`), such as the DAQP solve the
compiled filter step's one-call kernel makes. ``SAFE_ENVS_NATIVE=0`` turns native kernels off (every
step then runs its CPython source).
"""

from __future__ import annotations

import ast
import ctypes
import ctypes.util
import hashlib
import importlib.util
import os
import sys
import tempfile
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Iterator

try:
    import fcntl
except ImportError:  # Windows: kernels compile without the lock
    fcntl = None

NATIVE_ENV = "SAFE_ENVS_NATIVE"
"""Environment variable: ``0`` turns native kernels off."""

CACHE_ENV = "SAFE_ENVS_CACHE_DIR"
"""Environment variable: the folder of kernel sources and numba's cached machine code."""

POW_SYMBOL = "safe_envs_pow"
"""The C library's ``pow`` as the kernels call it (a name LLVM's library-call rewrites do not match)."""

_GLOBALS = {"math", "isfinite", "abs", "_pow"}
"""Names a kernel may read besides its arguments and locals."""


def external_function(symbol: str, function: Any, signature: Any) -> Any:
    """A C function (a ctypes function of a loaded library) as a numba ``ExternalFunction`` a kernel
    can call, registered with LLVM under ``symbol``: a name of ours, so that no library-call rewrite
    of LLVM applies and numba's disk cache resolves it again in every process that registers it
    (numba must be installed)."""
    import llvmlite.binding as llvm
    from numba import types

    llvm.add_symbol(symbol, ctypes.cast(function, ctypes.c_void_p).value)
    return types.ExternalFunction(symbol, signature)


@lru_cache(maxsize=1)
def _numba() -> tuple[object, object] | str:
    """(numba.njit, the external ``pow``), or why numba is not usable."""
    try:
        from numba import njit, types
    except ImportError as missing:
        return f"numba is not installed ({missing}; pip install 'safe-envs[fast]')"
    libm = ctypes.CDLL(ctypes.util.find_library("m") or None)
    return njit, external_function(POW_SYMBOL, libm.pow, types.float64(types.float64, types.float64))


def native_unavailable() -> str | None:
    """Why native kernels are off (numba missing, ``SAFE_ENVS_NATIVE=0``), or None when they are on."""
    if os.environ.get(NATIVE_ENV, "1").strip() == "0":
        return f"native kernels turned off ({NATIVE_ENV}=0)"
    found = _numba()
    return found if isinstance(found, str) else None


def libm_pow():
    """The external ``pow`` a kernel module imports as ``_pow`` (numba must be installed)."""
    found = _numba()
    if isinstance(found, str):
        raise ImportError(found)
    return found[1]


def cache_dir() -> Path:
    """Where kernel sources and their machine code are kept (module docstring)."""
    configured = os.environ.get(CACHE_ENV)
    if configured:
        return Path(configured)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "safe-envs" / "native"


class _KernelRewrite(ast.NodeTransformer):
    """``a ** b`` → ``_pow(a, b)`` and two-argument ``min``/``max`` → CPython's branches."""

    def visit_BinOp(self, node: ast.BinOp) -> ast.AST:
        self.generic_visit(node)
        if isinstance(node.op, ast.Pow):
            return ast.Call(ast.Name("_pow", ast.Load()), [node.left, node.right], [])
        return node

    def visit_Call(self, node: ast.Call) -> ast.AST:
        self.generic_visit(node)
        if isinstance(node.func, ast.Name) and node.func.id in ("min", "max") and len(node.args) >= 2 and not node.keywords:
            compare = ast.Lt() if node.func.id == "min" else ast.Gt()
            chosen = node.args[0]
            for candidate in node.args[1:]:
                # builtins.max(a, b) keeps a unless b > a: NaN and −0.0 follow the argument order
                chosen = ast.IfExp(ast.Compare(candidate, [compare], [chosen]), candidate, chosen)
            return chosen
        return node


def kernel_source(source: str, name: str, imports: dict[str, str] | None = None) -> str:
    """The module a kernel is compiled from: ``source`` (one ``def name(...)``) rewritten for numba
    (:class:`_KernelRewrite`), after the imports it may use. ``imports`` names numba functions the
    kernel may call, ``{name: "module:attribute"}`` (compiled machine code, such as the DAQP solve of
    :mod:`wrappers.qp._daqp_kernels`). Raises ValueError when the function reads a name that is not an
    argument, a local, one of ``math``, ``isfinite``, ``abs`` or an import (a bound Python object,
    which machine code cannot call)."""
    imports = imports or {}
    tree = ast.parse(source)
    functions = [node for node in tree.body if isinstance(node, ast.FunctionDef)]
    if len(functions) != 1 or functions[0].name != name or len(tree.body) != 1:
        raise ValueError(f"kernel source must hold exactly one function {name!r}")
    fn = functions[0]
    known = {a.arg for a in fn.args.args} | {n.id for n in ast.walk(fn) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
    foreign = sorted({n.id for n in ast.walk(fn) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)} - known - _GLOBALS - {"min", "max"} - set(imports))
    if foreign:
        raise ValueError(f"kernel reads Python objects: {', '.join(foreign)}")
    body = ast.unparse(ast.fix_missing_locations(_KernelRewrite().visit(tree)))
    imported = "".join(f"from {target.partition(':')[0]} import {target.partition(':')[2]} as {alias}\n" for alias, target in sorted(imports.items()))
    return "import math\nfrom math import isfinite\n\nfrom safe_envs.native import libm_pow\n" + imported + "\n_pow = libm_pow()\n\n\n" + body + "\n"


@lru_cache(maxsize=None)
def _imported_sources(targets: tuple[str, ...]) -> str:
    """The source files of the modules of ``targets`` (``"module:attribute"``): part of a kernel's cache
    key, since numba's cache of the kernel holds their machine code too and does not check their files."""
    texts = []
    for module in sorted({target.partition(":")[0] for target in targets}):
        origin = importlib.util.find_spec(module).origin
        texts.append(f"{module}\n{Path(origin).read_text()}")
    return "\n".join(texts)


def _write_once(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` unless it is there (atomically: study workers may race to write it;
    an existing file is not rewritten, so numba's cache index, keyed by its time stamp, stays valid)."""
    if path.exists():
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as out:
        out.write(text)
    os.replace(tmp, path)


@contextmanager
def _compile_lock(path: Path | None) -> Iterator[None]:
    """Hold an exclusive lock on ``path``'s lock file while numba compiles or loads it: of study
    workers building the same kernel on an empty cache, one compiles and the others wait, then load
    its machine code from numba's cache instead of compiling it too (a four-vehicle intersection
    kernel compiles for ≈ 15 s). No lock without a cache file or where ``fcntl`` is missing (Windows)."""
    if path is None or fcntl is None:
        yield
        return
    with open(path.with_suffix(".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def compile_kernel(source: str, name: str, signature: str, imports: dict[str, str] | None = None) -> Callable | str:
    """``source``'s function ``name`` compiled by numba for ``signature`` (a numba signature string,
    e.g. ``"UniTuple(float64, 3)(float64, float64[::1])"``), or why it cannot be: numba missing or
    off, a foreign name (:func:`kernel_source`; ``imports`` as there), a construct numba does not
    compile. Compiled once per process and cached on disk across processes (module docstring)."""
    off = native_unavailable()
    if off is not None:
        return off
    try:
        module_source = kernel_source(source, name, imports)
    except (SyntaxError, ValueError) as rejected:
        return str(rejected)
    return _compiled(module_source, name, signature, _imported_sources(tuple(sorted((imports or {}).values()))))


@lru_cache(maxsize=None)
def _compiled(module_source: str, name: str, signature: str, imported: str) -> Callable | str:
    njit, _ = _numba()
    digest = hashlib.sha256(f"{signature}\n{module_source}\n{imported}".encode()).hexdigest()[:24]
    module_name = f"safe_envs_kernel_{digest}"
    path = cache_dir() / f"{module_name}.py"
    try:
        _write_once(path, module_source)
        spec = importlib.util.spec_from_file_location(module_name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module
        spec.loader.exec_module(module)
        function, cache = getattr(module, name), True
    except OSError:  # no writable cache folder: compile from memory, without the on-disk cache
        namespace: dict = {}
        exec(compile(module_source, f"<kernel {digest}>", "exec"), namespace)
        function, cache = namespace[name], False
    try:
        with _compile_lock(path if cache else None):
            return njit(signature, cache=cache)(function)
    except Exception as failed:  # numba's typing and lowering errors have no common public base
        first = str(failed).strip().splitlines()[0] if str(failed).strip() else ""
        return f"numba could not compile it ({type(failed).__name__}: {first})"
