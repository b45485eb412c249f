"""How a 10⁻¹⁵ perturbation grows in the ``c-cbf`` closed loop on the potential well (thesis §6.4.1.1).

Two copies of the study's closed loop — ``safe_envs/PotentialWell-v0`` (6.54), the sinusoid-tracking nominal,
``c-cbf`` with the scenario's thesis gains (α(H) = γH³, the predictor–corrector law (6.35)–(6.40), P = 100I) —
run side by side; the second starts perturbed:

* ``w``: its weights multiplied by 1 + 10⁻¹⁵ at t_p = 0.01 s (after the first step at Δt = 10⁻²);
* ``x``: its plant state moved by 10⁻¹⁵ at t_p;
* ``x0``: its initial state x(0) = 10⁻¹⁵ instead of the thesis's 0 (t_p = 0: the perturbation passes through
  Remark 6.2's correction of w(0) at reset).

Per step we record x, w, u, the QP status, b_{2c+1} (6.40) and the condition number of ∇²_wΦ, the c×c matrix
(6.36)–(6.37) solve with. The separation d(t) = max(|Δx|, ‖Δw‖_∞) gives the finite-time growth rate

    λ(τ) = ln(d(t_τ)/d₀) / (t_τ − t_p),   t_τ = the first time d ≥ τ,

with d₀ = d(t_p) the perturbation's size and τ = 10⁻⁶ (well before d saturates at O(1)).
A growth that is the forward-Euler step of a stiff law (P·Δt = 1 at Δt = 10⁻²) shrinks when Δt shrinks at
the same horizon (env option ``dt``) or when the weights are sub-stepped (``c-cbf`` option ``substeps``);
a growth of the continuous law itself converges to a Δt-independent λ.

Run ``OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 PYTHONPATH=. python benchmarks/ccbf_sensitivity.py``
(``--quick``: Δt = 10⁻² and 10⁻³ only, horizon 0.5 s). Prints one table row per case and the process CPU time.

``--study``: instead, the ``potential-well`` study's own trial function
(:func:`safe_envs.app.studies.potential_well.run_one`, the variants of ``configs/potential-well.yaml``) with
x(0) ∈ {0, +10⁻¹⁵, −10⁻¹⁵}, and ``--dt`` for another Δt; prints the study's per-trial metrics for the three
x(0) side by side (``--variants`` selects variants).
"""

from __future__ import annotations

import argparse
import math
import resource
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from safe_envs.app.studies.consolidated_runs import make_filtered

ENV_ID = "safe_envs/PotentialWell-v0"
#: the relative w perturbation and the absolute x(0) perturbation
PERTURBATION = 1e-15
#: the separation at which the growth rate is read (d saturates at O(1) once the runs part)
THRESHOLD = 1e-6
#: when the w and x perturbations are applied [s]
T_PERTURB = 0.01


def _condition(env):
    """The ``c-cbf`` filter's ConsolidatedCBF."""
    while not hasattr(env, "conditions"):
        env = env.env
    return env.conditions[0]


class HessianRecorder:
    """Records cond(∇²_wΦ) of every rates() call of a predictor–corrector law; returns the law's rates unchanged.

    ∇²_wΦ is recomputed from the same state with the law's own ``barrier_derivatives`` (no new math)."""

    def __init__(self, law) -> None:
        self.law, self._rates = law, law.rates
        self.conds: list[float] = []
        law.rates = self

    def __call__(self, state):
        rates = self._rates(state)
        _, phi_ww, _, _ = self.law.barrier_derivatives(state, self.law._viability(state))
        self.conds.append(float(np.linalg.cond(phi_ww)))
        return rates


@dataclass
class Run:
    t: np.ndarray
    x: np.ndarray
    w: np.ndarray  # (steps + 1, c): w after reset, then after every step
    status: list
    b: np.ndarray
    cond: np.ndarray


def closed_loop(dt: float, horizon: float, gamma: float, theta: float, gain: float, substeps: int,
                perturb: str | None, stop_unviable: bool = False) -> Run:
    """One run of the study's loop (the scenario's nominal agent) with Δt = ``dt``; ``perturb`` in (None, "w", "x", "x0");
    ``stop_unviable``: stop at the first step whose b_{2c+1} (6.40) is positive (outside 𝒲)."""
    from agents.registry import make_agent

    opts = {"alpha": f"cubic:{gamma}", "substeps": substeps, "adaptation": {"gain": gain}}
    env = make_filtered(ENV_ID, {"dt": dt, "horizon": horizon, "reference_phase": theta}, "c-cbf", opts)
    cond = _condition(env)
    recorder = HessianRecorder(cond.adaptation)
    base = env.unwrapped
    agent = make_agent(None, env)
    env.reset(seed=0, options={"initial_state": [PERTURBATION]} if perturb == "x0" else None)
    nudge_at = 0 if perturb in (None, "x0") else int(round(T_PERTURB / dt))
    t, x, w, status, b = [base.t], [float(base.state[0])], [cond.w.copy()], [], []
    done = False
    while not done:
        if len(status) == nudge_at and perturb == "w":
            cond.w = cond.w * (1.0 + PERTURBATION)
            w[-1] = cond.w.copy()
        elif len(status) == nudge_at and perturb == "x":
            base._state = base._state + PERTURBATION  # the env has no public state setter: a nudge between two steps
            x[-1] = float(base.state[0])
        _, _, terminated, truncated, info = env.step(np.asarray(agent.act(base.state, base.t), dtype=float))
        done = terminated or truncated
        s = info["safety"]
        t.append(base.t)
        x.append(float(base.state[0]))
        w.append(cond.w.copy())
        status.append(s["status"])
        b.append(s["consolidated"]["b_viability"])
        if not math.isfinite(x[-1]) or abs(x[-1]) > 3.0:  # past a well: the state escapes to ±∞
            break
        if stop_unviable and b[-1] > 0.0:
            break
    return Run(np.asarray(t), np.asarray(x), np.asarray(w), status, np.asarray(b), np.asarray(recorder.conds))


def separation(a: Run, b: Run) -> tuple[np.ndarray, np.ndarray]:
    """(times, d(t) = max(|Δx|, ‖Δw‖_∞)) over the common steps of two runs."""
    n = min(len(a.t), len(b.t))
    d = np.maximum(np.abs(a.x[:n] - b.x[:n]), np.max(np.abs(a.w[:n] - b.w[:n]), axis=1))
    return a.t[:n], d


def growth(a: Run, b: Run, t_p: float) -> dict:
    """d₀ = d(t_p), λ(τ) and t_τ (None if d never reaches τ after t_p, or d₀ ≥ τ already) and the
    amplification max d / d₀ over [t_p, T]."""
    t, d = separation(a, b)
    k0 = int(np.argmin(np.abs(t - t_p)))
    d0 = float(d[k0])
    hit = np.flatnonzero(d[k0 + 1:] >= THRESHOLD)
    t_tau = lam = None
    if hit.size and d0 < THRESHOLD:
        k = k0 + 1 + int(hit[0])
        t_tau, lam = float(t[k]), math.log(d[k] / d0) / float(t[k] - t[k0])
    return {"d0": d0, "t_tau": t_tau, "lambda": lam, "amplification": float(d[k0:].max() / d0), "d_end": float(d[-1])}


def run_case(ref: Run, dt, horizon, gamma, theta, gain, substeps, perturb) -> dict:
    """The growth of ``perturb`` against the unperturbed run ``ref`` of the same case."""
    moved = closed_loop(dt, horizon, gamma, theta, gain, substeps, perturb)
    infeasible = sum(s != "optimal" for s in ref.status)
    return {
        "dt": dt, "gain": gain, "substeps": substeps, "perturb": perturb,
        **growth(ref, moved, 0.0 if perturb == "x0" else T_PERTURB),
        "steps": len(ref.status), "infeasible": infeasible, "max_b": float(np.max(ref.b)),
        "max_cond": float(np.max(ref.cond)), "median_cond": float(np.median(ref.cond)),
        "max_abs_x": float(np.max(np.abs(ref.x))),
    }


def _fmt(v, spec):
    return "—" if v is None else format(v, spec)


STUDY_X0 = (0.0, PERTURBATION, -PERTURBATION)
STUDY_METRICS = (("min_h1", ".4f"), ("min_h2", ".4f"), ("safe", ""), ("feasible_steps", "d"), ("steps", "d"),
                 ("max_b", ".3g"), ("tracking_rms", ".3f"))


def study_metrics(dt: float | None, variants: list[str] | None) -> None:
    """The study's per-trial metrics at x(0) = 0, ±10⁻¹⁵ (one row per trial and x(0)), then how many trials changed."""
    import tempfile

    import yaml

    from safe_envs.app.studies.potential_well import run_one
    from safe_envs.config import configs_dir

    cfg = yaml.safe_load((configs_dir() / "potential-well.yaml").read_text())
    all_variants = {"thesis": {}, **cfg["variants"]}
    chosen = list(all_variants) if not variants else variants
    env = {} if dt is None else {"dt": dt}
    print(f"potential-well study trials (seed {cfg['seed']}, Δt = {dt or 'the scenario default'}), x(0) ∈ {STUDY_X0}")
    print("| trial | x(0) | " + " | ".join(m for m, _ in STUDY_METRICS) + " |")
    print("|---" * (2 + len(STUDY_METRICS)) + "|")
    changed, total = {"safe": 0, "feasible_steps": 0, "any": 0}, 0
    with tempfile.TemporaryDirectory() as traj_dir:
        for variant in chosen:
            for theta in cfg["thetas"]:
                for gamma in cfg["gammas"]:
                    key = {"variant": variant, "theta": float(theta), "gamma": float(gamma), "seed": cfg["seed"]}
                    rows = [run_one(key, {**env, "initial_state": x0}, all_variants, traj_dir, float(cfg["abort_box"]))
                            for x0 in STUDY_X0]
                    label = f"{variant} γ={gamma} θ={'π' if theta else '0'}"
                    for x0, r in zip(STUDY_X0, rows):
                        cells = " | ".join(_fmt(r[m], f) if f else str(r[m]) for m, f in STUDY_METRICS)
                        print(f"| {label} | {x0:g} | {cells} |", flush=True)
                    total += 1
                    changed["safe"] += len({r["safe"] for r in rows}) > 1
                    changed["feasible_steps"] += len({r["feasible_steps"] for r in rows}) > 1
                    changed["any"] += any(r[m] != rows[0][m] for r in rows for m, _ in STUDY_METRICS)
    print(f"trials whose outcome differs between the three x(0): safe {changed['safe']}/{total}, "
          f"feasible steps {changed['feasible_steps']}/{total}, any metric {changed['any']}/{total}")


def first_exit(dts, horizon: float, gamma: float, theta: float) -> None:
    """The first time b_{2c+1} > 0 (the state of the law leaves 𝒲) at each Δt: if it converges as Δt → 0, the
    exit is the continuous law's (Int 𝒲 ≠ ∅ fails along the flow), not the step's."""
    print(f"first exit from 𝒲 (b_{{2c+1}} > 0), γ = {gamma}, θ = {theta}, P = 100, horizon {horizon} s")
    print("| Δt | t_exit [s] | x(t_exit) | w(t_exit) | min b before | max cond ∇²_wΦ before | infeasible before |")
    print("|---|---|---|---|---|---|---|")
    for dt in dts:
        r = closed_loop(dt, horizon, gamma, theta, 100.0, 1, None, stop_unviable=True)
        out = r.b[-1] > 0.0
        before = r.b[:-1] if out else r.b
        k = len(r.b) - 1  # b[k] is the row's at the start of step k: at t[k], x[k], w[k]
        print(f"| {dt:g} | {r.t[k]:.4f}{'' if out else ' (none)'} | {r.x[k]:.4f} | {np.round(r.w[k], 3).tolist()} | "
              f"{before.min():.3g} | {r.cond[:len(before)].max():.3g} | {sum(s != 'optimal' for s in r.status[:len(before)])} |",
              flush=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="Δt ∈ {1e-2, 1e-3}, horizon 0.5 s, P = 100 only")
    ap.add_argument("--horizon", type=float, default=1.0)
    ap.add_argument("--gamma", type=float, default=0.1, help="α(H) = γH³ (the scenario's default γ)")
    ap.add_argument("--theta", type=float, default=0.0)
    ap.add_argument("--dts", type=float, nargs="+", default=None,
                    help="only these Δt, at the thesis gain P = 100 without sub-steps (default: the full case list)")
    ap.add_argument("--first-exit", action="store_true", help="the first time b_{2c+1} > 0 at each of --dts instead")
    ap.add_argument("--study", action="store_true", help="the study's metrics at x(0) = 0, ±1e-15 instead")
    ap.add_argument("--dt", type=float, default=None, help="--study: Δt (default: the scenario's 1e-2)")
    ap.add_argument("--variants", nargs="*", default=None, help="--study: variants (default: all of the config)")
    args = ap.parse_args(argv)
    if args.study or args.first_exit:
        start = resource.getrusage(resource.RUSAGE_SELF)
        if args.study:
            study_metrics(args.dt, args.variants)
        else:
            first_exit(args.dts or (1e-3, 3e-4, 1e-4), args.horizon, args.gamma, args.theta)
        used = resource.getrusage(resource.RUSAGE_SELF)
        print(f"process CPU: {used.ru_utime - start.ru_utime:.1f} s user + {used.ru_stime - start.ru_stime:.1f} s system; "
              f"load average {Path('/proc/loadavg').read_text().split()[0]}")
        return
    horizon = 0.5 if args.quick else args.horizon
    dts = tuple(args.dts) if args.dts else (1e-2, 1e-3) if args.quick else (1e-2, 1e-3, 1e-4)
    # (Δt, P, substeps): the thesis gain at three Δt, sub-stepped ẇ at the author's Δt, and smaller gains
    cases = [(dt, 100.0, 1) for dt in dts]
    if not (args.quick or args.dts):
        cases += [(1e-2, 100.0, 10), (1e-2, 100.0, 100), (1e-2, 10.0, 1), (1e-2, 1.0, 1), (1e-3, 10.0, 1)]
    start = resource.getrusage(resource.RUSAGE_SELF)
    print(f"c-cbf on {ENV_ID}: γ = {args.gamma}, θ = {args.theta}, horizon {horizon} s, τ = {THRESHOLD:g}")
    print("| Δt | P | substeps | perturbed | d₀ | t_τ [s] | λ(τ) [1/s] | max d/d₀ | d(T) | steps | infeasible | max b_{2c+1} | median / max cond ∇²_wΦ | max abs(x) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    refs = {}
    for dt, gain, sub in cases:
        refs[(dt, gain, sub)] = ref = closed_loop(dt, horizon, args.gamma, args.theta, gain, sub, None)
        for perturb in ("w", "x", "x0"):
            r = run_case(ref, dt, horizon, args.gamma, args.theta, gain, sub, perturb)
            print(f"| {dt:g} | {gain:g} | {sub} | {perturb} | {r['d0']:.2g} | {_fmt(r['t_tau'], '.3f')} | "
                  f"{_fmt(r['lambda'], '.1f')} | {r['amplification']:.3g} | {r['d_end']:.3g} | {r['steps']} | "
                  f"{r['infeasible']} | {r['max_b']:.3g} | {r['median_cond']:.3g} / {r['max_cond']:.3g} | "
                  f"{r['max_abs_x']:.4f} |", flush=True)
    # does the discretization converge? x(t) of the P = 100 runs against the finest Δt on the coarse grid
    fine = refs[(dts[-1], 100.0, 1)]
    for dt in dts[:-1]:
        coarse = refs[(dt, 100.0, 1)]
        n = min(len(coarse.t), int(round((len(fine.t) - 1) * dts[-1] / dt)) + 1)
        step = int(round(dt / dts[-1]))
        dx = np.abs(coarse.x[:n] - fine.x[: step * (n - 1) + 1 : step])
        print(f"max |x_Δt={dt:g} − x_Δt={dts[-1]:g}| over [0, {coarse.t[n - 1]:.2f}] s: {dx.max():.3g}")
    used = resource.getrusage(resource.RUSAGE_SELF)
    print(f"process CPU: {used.ru_utime - start.ru_utime:.1f} s user + {used.ru_stime - start.ru_stime:.1f} s system; "
          f"load average {Path('/proc/loadavg').read_text().split()[0]}")


if __name__ == "__main__":
    main()
