"""Batched-filter benchmark: µs per state-step of the batched CBF filter against the single filter in a loop and cbfpy.

All figures come from one run on the same states. Two problems on ``ShootTheGap-v0`` (2 controls,
|u_j| ≤ 2.5, the standard CBF rows (2.4) with α(h) = h and θ̂ = 0, unit weights):

* ``1-row`` — one ellipse (``obstacle_1``): the batched filter takes the closed-form one-row path;
* ``3-row`` — three ellipses (``ellipse_centers`` (1, −6), (1, 4), (3, −1)): the batched filter takes
  the exact active-set enumeration of :mod:`wrappers.qp.batched`; the single filter uses DAQP;
* ``3.60`` — the scenario's thesis QP (3.60) on its two ellipses: relaxed rows (3.60e) with δ₁, δ₂ and
  the FxT-CLF row (3.60d) with δ₀, five decision variables (the KKT working sets of
  :mod:`wrappers.qp.batched_kkt`); ours only (cbfpy has no such QP to compare with).

States: uniform in [−1, 3] × [−3, 1] outside every ellipse; nominal inputs uniform in [−4, 4]²
(so both the rows and the box bind). For each batch size B ∈ {1, 10³, 10⁴, 10⁵} we time

* ``batched``: :meth:`wrappers.vector_filter.VectorSafetyFilter.filter` on the B states (rows from the
  spec, the batch solve, fallback) — µs per state; ``batched_qp``: the batch solve alone, on the
  filter's rows;
* ``single``: :meth:`wrappers.filter.SafetyFilter.filter` (the compiled single-env step) in a Python
  loop — µs per state (on at most 2000 of the states: a loop's cost per state does not depend on B);
* ``cbfpy_qpax`` / ``cbfpy_elastiqp``: cbfpy's ``CBF.safety_filter``, ``jax.jit(jax.vmap(...))``
  (jit only at B = 1), float64, with its default qpax backend on the hard QP (``relax_qp=False``)
  and its elastiqp backend (always l1-relaxed; default penalties), when cbfpy is installed.

Agreement: max |u − u_batched| over the states both candidates call feasible. Timing: :class:`Timer`
(candidates interleaved round-robin; per candidate the best wall time and the best process CPU time;
columns ``name`` and ``name_cpu``, µs per state).
Run ``python benchmarks/batched_filter.py`` (``--quick``: B ≤ 10³, one round; ``--case NAME`` (repeatable):
only those problems; ``--sizes 1000,10000``: only those batch sizes).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from time import perf_counter, process_time

os.environ.setdefault("JAX_ENABLE_X64", "True")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")

import gymnasium as gym
import numpy as np

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import safe_envs  # noqa: F401
from wrappers import make_filter
from wrappers.qp import solve_one_row_box_batch
from wrappers.qp.batched import solve_rows_box_batch

ENV_ID = "safe_envs/ShootTheGap-v0"
PLAIN = {"relaxation": None, "clf": None}
#: case: (env config, filter options, whether cbfpy has the same QP)
CASES = {
    "1-row": ({}, {**PLAIN, "constraints": ["obstacle_1"]}, True),
    "3-row": ({"ellipse_centers": [[1.0, -6.0], [1.0, 4.0], [3.0, -1.0]]}, PLAIN, True),
    "3.60": ({}, {}, False),
}
SINGLE_LOOP_MAX = 2000
SIZES = (1, 1000, 10_000, 100_000)
ROUNDS = 3
MIN_SECONDS = 0.5
MAX_PASSES = 200


def _states(config: dict, batch: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    spec = gym.make(ENV_ID, config=config).unwrapped.safety_spec
    out = np.empty((0, 2))
    while len(out) < batch:
        z = rng.uniform([-1.0, -3.0], [3.0, 1.0], (2 * batch + 10, 2))
        safe = np.all([c.value(0.0, z) > 0.0 for c in spec.constraints], axis=0)
        out = np.vstack([out, z[safe]])
    return out[:batch], rng.uniform(-4.0, 4.0, (batch, 2))


class Timer:
    """Interleaved timing of several candidates on one problem set: each round runs every candidate once
    (a round-robin, so a burst of load on the shared VM hits all of them alike). Per candidate it keeps the
    best wall time (``perf_counter``) and the best process CPU time (``process_time``: what the pass cost
    this process, whatever else the VM ran) over at least ``rounds`` passes, more while a candidate's
    passes sum to less than ``MIN_SECONDS`` (at most ``MAX_PASSES``). A warm-up pass (which includes jit
    compilation) comes first."""

    def __init__(self, rounds: int) -> None:
        self.rounds = rounds

    def run(self, candidates: dict) -> dict[str, tuple[float, float]]:
        for fn in candidates.values():
            fn()
        wall = {name: [] for name in candidates}
        cpu = {name: [] for name in candidates}
        pending = set(candidates)
        while pending:
            for name in list(pending):
                start, start_cpu = perf_counter(), process_time()
                candidates[name]()
                cpu[name].append(process_time() - start_cpu)
                wall[name].append(perf_counter() - start)
                passes = len(wall[name])
                if passes >= self.rounds and (sum(wall[name]) >= MIN_SECONDS or passes >= MAX_PASSES):
                    pending.discard(name)
        return {name: (min(wall[name]), min(cpu[name])) for name in candidates}


def _ours(config, options, z, u_nom):
    """Candidates ``batched`` (rows + solve + fallback), ``batched_qp`` (the solve alone, on the rows the
    filter built) and ``single`` (the compiled single filter in a loop over ≤ SINGLE_LOOP_MAX states),
    with a function returning their answers for the agreement columns."""
    batch = len(z)
    venv = make_filter(gym.make_vec(ENV_ID, num_envs=batch, vectorization_mode="vector_entry_point", config=config), "cbf", **options)
    venv.reset(seed=0)
    t = np.zeros(batch)
    a, b, _ = venv.rows(t, z)
    z_nom = np.concatenate([u_nom, np.broadcast_to(venv._z_target, (batch, venv._z_target.size))], axis=1)

    def solve():
        if venv.labels is None:
            return solve_one_row_box_batch(venv._d_u, u_nom, a[:, 0], b[:, 0], venv._lo, venv._hi)
        return solve_rows_box_batch(venv._d, z_nom, a, b, venv._lb, venv._ub)
    single = make_filter(gym.make(ENV_ID, config=config), "cbf", **options)
    single.reset(seed=0)
    k = min(batch, SINGLE_LOOP_MAX)
    results = []

    def loop():
        results.clear()
        results.extend(single.filter(0.0, z[i], u_nom[i]) for i in range(k))

    def answers():
        u, feasible = venv.filter(t, z, u_nom)[:2]
        loop()
        u_single = np.array([r[0] for r in results])
        ok_single = np.array([r[1]["status"] == "optimal" for r in results])
        both = feasible[:k] & ok_single
        return u, feasible, {
            "status_agree": float(np.mean(feasible[:k] == ok_single)),
            "max_diff_single": float(np.max(np.abs(u_single[both] - u[:k][both]))) if both.any() else float("nan"),
            "feasible": float(feasible.mean()),
        }

    return {"batched": lambda: venv.filter(t, z, u_nom), "batched_qp": solve, "single": loop}, {"single": k}, answers


def _cbfpy_filter(config, options, backend):
    import jax
    import jax.numpy as jnp
    from cbfpy import CBF, CBFConfig

    spec = gym.make(ENV_ID, config=config).unwrapped.safety_spec
    names = options.get("constraints") or spec.names
    ellipses = [spec.constraint(n) for n in names]
    centers = jnp.array([c.center for c in ellipses])
    inv_sq = jnp.array([c.inv_sq for c in ellipses])

    class Gap(CBFConfig):
        def __init__(self):
            kw = {"relax_qp": True, "backend": "elastiqp"} if backend == "elastiqp" else {"relax_qp": False}
            super().__init__(n=2, m=2, u_min=jnp.array([-2.5, -2.5]), u_max=jnp.array([2.5, 2.5]), **kw)

        def f(self, z):
            return jnp.zeros(2)

        def g(self, z):
            return jnp.eye(2)

        def h_1(self, z):
            return jnp.sum((z - centers) ** 2 * inv_sq, axis=1) - 1.0

    cbf = CBF.from_config(Gap())
    return jax, cbf.safety_filter


def _jax_runner(jax, fn, z, u_nom, batched: bool):
    """A no-argument call of the jitted (and, for a batch, vmapped) filter that waits for its result."""
    jitted = jax.jit(jax.vmap(fn) if batched else fn)
    zz, uu = jax.numpy.asarray(z), jax.numpy.asarray(u_nom)
    return lambda: jitted(zz, uu).block_until_ready()


def _cbfpy(config, options, z, u_nom):
    """Candidates ``cbfpy_qpax`` and ``cbfpy_elastiqp`` (jit, and vmap for B > 1), and their answers."""
    batch = len(z)
    runs = {}
    for backend in ("qpax", "elastiqp"):
        jax, fn = _cbfpy_filter(config, options, backend)
        runs[f"cbfpy_{backend}"] = _jax_runner(jax, fn, z[0] if batch == 1 else z, u_nom[0] if batch == 1 else u_nom, batched=batch > 1)

    def answers(u_ref, feasible):
        out = {}
        for name, run in runs.items():
            u = np.asarray(run()).reshape(batch, 2)
            out[f"max_diff_{name[6:]}"] = float(np.max(np.abs(u[feasible] - u_ref[feasible]))) if feasible.any() else float("nan")
        return out

    return runs, answers


def main(quick: bool = False, cases: list[str] | None = None, sizes: tuple[int, ...] | None = None) -> dict:
    try:
        import cbfpy  # noqa: F401

        have_cbfpy = True
    except ImportError:
        have_cbfpy = False
    sizes = sizes or ((1, 1000) if quick else SIZES)
    unknown = sorted(set(cases or ()) - set(CASES))
    if unknown:
        raise SystemExit(f"unknown --case {', '.join(unknown)}; the cases are {', '.join(CASES)}")
    timer = Timer(1 if quick else ROUNDS)
    rng = np.random.default_rng(0)
    table = {}
    print(f"load average at start: {Path('/proc/loadavg').read_text().split()[:3] if Path('/proc/loadavg').exists() else 'n/a'}")
    for case, (config, options, comparable) in CASES.items():
        if cases and case not in cases:
            continue
        z_all, u_all = _states(config, max(sizes), rng)
        for batch in sizes:
            z, u_nom = z_all[:batch], u_all[:batch]
            candidates, states, answers = _ours(config, options, z, u_nom)
            with_cbfpy = have_cbfpy and comparable
            if with_cbfpy:
                jax_candidates, jax_answers = _cbfpy(config, options, z, u_nom)
                candidates.update(jax_candidates)
            times = timer.run(candidates)
            row = {}
            for name, (wall, cpu) in times.items():
                per = states.get(name, batch)
                row[name] = 1e6 * wall / per
                row[f"{name}_cpu"] = 1e6 * cpu / per
            u, feasible, agreement = answers()
            row.update(agreement)
            if with_cbfpy:
                row.update(jax_answers(u, feasible))
            table[(case, batch)] = row
            cells = "  ".join(f"{k} {v:.4g}" for k, v in row.items())
            print(f"{case:5s} B={batch:<6d} {cells}", flush=True)
    if not have_cbfpy:
        print("cbfpy is not installed: no cbfpy columns")
    return table


def _sizes(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--sizes takes comma-separated integers, got {text!r}") from None
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"--sizes must be ≥ 1, got {text!r}")
    return sizes


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="µs per state-step of the batched CBF filter (module docstring)")
    parser.add_argument("--quick", action="store_true", help="B ≤ 10³, one round")
    parser.add_argument("--case", action="append", choices=tuple(CASES), help="only this problem (repeatable; default: all)")
    parser.add_argument("--sizes", type=_sizes, default=None, help="comma-separated batch sizes (default: 1,1000,10000,100000)")
    args = parser.parse_args()
    main(quick=args.quick, cases=args.case, sizes=args.sizes)
