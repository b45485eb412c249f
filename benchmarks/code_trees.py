"""Run a function of the benchmarks in a worker process on another checkout of this project.

``TreeWorker(path)`` starts ``python benchmarks/code_trees.py --serve`` with ``PYTHONPATH=path``, so
the worker imports ``safe_envs`` and ``wrappers`` from that tree (e.g. ``/work/main``) while the
calling benchmark imports this one. ``worker.call("module:function", *args)`` pickles the call to
the worker, which imports ``module`` from *this* benchmarks folder (the benchmark code is the same
on both sides; only the package under test differs) and returns the result. Two workers on two
trees, called in turn, give measurements interleaved round by round.
"""

from __future__ import annotations

import importlib
import os
import pickle
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


class TreeWorker:
    """One worker process whose ``safe_envs``/``wrappers`` come from the checkout at ``tree``."""

    def __init__(self, tree: str | Path) -> None:
        self.tree = str(Path(tree).resolve())
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([self.tree, str(HERE)]))
        env.setdefault("OPENBLAS_NUM_THREADS", "1")
        env.setdefault("OMP_NUM_THREADS", "1")
        self._target = ""
        self._proc = subprocess.Popen([sys.executable, str(HERE / "code_trees.py"), "--serve"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)

    def call(self, target: str, *args):
        """``module:function(*args)`` in the worker; returns its result (raises if it raised)."""
        self.submit(target, *args)
        return self.result()

    def submit(self, target: str, *args) -> None:
        """Start the call without waiting (two workers then run at the same time); see :meth:`result`."""
        self._target = target
        pickle.dump((target, args), self._proc.stdin)
        self._proc.stdin.flush()

    def result(self):
        target = self._target
        ok, value = pickle.load(self._proc.stdout)
        if not ok:
            raise RuntimeError(f"worker on {self.tree} failed in {target}:\n{value}")
        return value

    def close(self) -> None:
        if self._proc.poll() is None:
            self._proc.stdin.close()
            self._proc.wait()


def _serve() -> None:
    import traceback

    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # prints of the called code must not corrupt the pickle stream
    while True:
        try:
            target, args = pickle.load(stdin)
        except EOFError:
            return
        module, name = target.split(":")
        try:
            result = (True, getattr(importlib.import_module(module), name)(*args))
        except Exception:  # the traceback goes back to the caller, which raises it
            result = (False, traceback.format_exc())
        pickle.dump(result, stdout)
        stdout.flush()


if __name__ == "__main__" and sys.argv[1:] == ["--serve"]:
    _serve()
