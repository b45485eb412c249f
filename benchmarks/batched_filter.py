"""Batched-filter benchmark: µs per state-step of the batched CBF filter against the single filter in a loop and cbfpy.

All figures come from one run on the same states. Two problems on ``ShootTheGap-v0`` (2 controls,
|u_j| ≤ 2.5, the standard CBF rows (2.4) with α(h) = h and θ̂ = 0, unit weights):

* ``1-row`` — one ellipse (``obstacle_1``): the batched filter takes the closed-form one-row path;
* ``3-row`` — three ellipses (``ellipse_centers`` (1, −6), (1, 4), (3, −1)): the batched filter takes
  the exact active-set enumeration of :mod:`wrappers.qp.batched`; the single filter uses DAQP.

States: uniform in [−1, 3] × [−3, 1] outside every ellipse; nominal inputs uniform in [−4, 4]²
(so both the rows and the box bind). For each batch size B ∈ {1, 10³, 10⁵} we time

* ``batched``: :meth:`wrappers.vector_filter.VectorSafetyFilter.filter` on the B states (rows from the
  spec, the batch solve, fallback) — µs per state; ``batched_qp``: its solve alone;
* ``single``: :meth:`wrappers.filter.SafetyFilter.filter` (the compiled single-env step) in a Python
  loop — µs per state (on at most 2000 of the states: a loop's cost per state does not depend on B);
* ``cbfpy_qpax`` / ``cbfpy_elastiqp``: cbfpy's ``CBF.safety_filter``, ``jax.jit(jax.vmap(...))``
  (jit only at B = 1), float64, with its default qpax backend on the hard QP (``relax_qp=False``)
  and its elastiqp backend (always l1-relaxed; default penalties), when cbfpy is installed.

Agreement: max |u − u_batched| over the states every candidate calls feasible. Each figure is the
best of at least ``ROUNDS`` timed passes, more for short passes (as many as fit in 0.5 s, at most
200), after a warm-up pass (which includes jit compilation).
Run ``python benchmarks/batched_filter.py`` (``--quick``: B ≤ 10³, one round).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from time import perf_counter

os.environ.setdefault("JAX_ENABLE_X64", "True")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")

import gymnasium as gym
import numpy as np

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import safe_envs  # noqa: F401
from wrappers import make_filter

ENV_ID = "safe_envs/ShootTheGap-v0"
CASES = {
    "1-row": ({}, {"constraints": ["obstacle_1"]}),
    "3-row": ({"ellipse_centers": [[1.0, -6.0], [1.0, 4.0], [3.0, -1.0]]}, {}),
}
PLAIN = {"relaxation": None, "clf": None}
SINGLE_LOOP_MAX = 2000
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


def _best(fn, rounds: int) -> float:
    """Best time of at least ``rounds`` passes, and of as many as fit in ``MIN_SECONDS`` (at most
    ``MAX_PASSES``): on a shared VM a short pass is often preempted, the best pass is not."""
    fn()
    times = []
    while len(times) < rounds or (sum(times) < MIN_SECONDS and len(times) < MAX_PASSES):
        start = perf_counter()
        fn()
        times.append(perf_counter() - start)
    return min(times)


def _ours(config, options, z, u_nom, rounds):
    batch = len(z)
    venv = make_filter(gym.make_vec(ENV_ID, num_envs=batch, vectorization_mode="vector_entry_point", config=config), "cbf", **PLAIN, **options)
    venv.reset(seed=0)
    t = np.zeros(batch)
    solve = []

    def batched():
        venv.filter(t, z, u_nom)

    def batched_qp():
        solve.append(venv.filter(t, z, u_nom)[-1])

    per_state = _best(batched, rounds) / batch
    _best(batched_qp, rounds)
    u, feasible = venv.filter(t, z, u_nom)[:2]
    single = make_filter(gym.make(ENV_ID, config=config), "cbf", **PLAIN, **options)
    single.reset(seed=0)
    k = min(batch, SINGLE_LOOP_MAX)
    results = []

    def loop():
        results.clear()
        results.extend(single.filter(0.0, z[i], u_nom[i]) for i in range(k))

    single_per_state = _best(loop, rounds) / k
    u_single = np.array([r[0] for r in results])
    ok_single = np.array([r[1]["status"] == "optimal" for r in results])
    both = feasible[:k] & ok_single
    return {
        "batched": 1e6 * per_state,
        "batched_qp": 1e6 * min(solve) / batch,
        "single": 1e6 * single_per_state,
        "status_agree": float(np.mean(feasible[:k] == ok_single)),
        "max_diff_single": float(np.max(np.abs(u_single[both] - u[:k][both]))) if both.any() else float("nan"),
        "feasible": float(feasible.mean()),
    }, u, feasible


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


def _cbfpy(config, options, z, u_nom, u_ref, feasible, rounds):
    out = {}
    for backend in ("qpax", "elastiqp"):
        jax, fn = _cbfpy_filter(config, options, backend)
        batch = len(z)
        run = _jax_runner(jax, fn, z[0] if batch == 1 else z, u_nom[0] if batch == 1 else u_nom, batched=batch > 1)
        per_state = _best(run, rounds) / batch
        u = np.asarray(run()).reshape(batch, 2)
        out[f"cbfpy_{backend}"] = 1e6 * per_state
        out[f"max_diff_{backend}"] = float(np.max(np.abs(u[feasible] - u_ref[feasible]))) if feasible.any() else float("nan")
    return out


def main(quick: bool = False) -> dict:
    try:
        import cbfpy  # noqa: F401

        have_cbfpy = True
    except ImportError:
        have_cbfpy = False
    sizes = (1, 1000) if quick else (1, 1000, 100_000)
    rounds = 1 if quick else ROUNDS
    rng = np.random.default_rng(0)
    table = {}
    for case, (config, options) in CASES.items():
        z_all, u_all = _states(config, max(sizes), rng)
        for batch in sizes:
            z, u_nom = z_all[:batch], u_all[:batch]
            row, u, feasible = _ours(config, options, z, u_nom, rounds)
            if have_cbfpy:
                row.update(_cbfpy(config, options, z, u_nom, u, feasible, rounds))
            table[(case, batch)] = row
            cells = "  ".join(f"{k} {v:.4g}" for k, v in row.items())
            print(f"{case:5s} B={batch:<6d} {cells}", flush=True)
    if not have_cbfpy:
        print("cbfpy is not installed: no cbfpy columns")
    return table


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
