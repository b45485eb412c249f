"""``safe-envs reproduce stochastic-robot`` — thesis §5.1.3 / §5.3.1: Tables 5.1 and 5.2, Figs 5.1 and 5.2.

Each row runs N trials (default 100 000) of Example 5.1 on the native vector env behind the batched
S-CBF (5.6) or RA-CBF (5.12) filter, with the nominal input u₀ = −k(z − s_g). Trial i of every row
uses the seed ``trial_seed(seed, i)`` (the i-th child of ``SeedSequence(seed).spawn``; --seed 1
shares no trial with --seed 0), so rows see the same noise realizations and a row's result does not depend
on how it is chunked. A chunk of trials is the unit stored in ``trials.jsonl`` (a killed run resumes
at the first missing chunk) and the unit ``--workers`` parallelizes over.

Measured ρ: the fraction of trials whose state leaves S = {B < 1} at some step of [0, T] (the
stopped process of Definition 5.2 sampled at the simulation steps), with a Wilson 95 % interval.
Theoretical ρ: (5.7) for S-CBF rows, the specified ρ_d (Theorem 5.2) for RA-CBF rows.
"""

from __future__ import annotations

import functools
from pathlib import Path

import gymnasium as gym
import numpy as np

from safe_envs.app.plotting import new_figure, save_figure
from safe_envs.app.studies.base import StudyContext, StudyResult, format_table, proportion_ci95, run_trials, trial_seed

ENV_ID = "safe_envs/StochasticRobot-v0"


def _make(n: int, env_overrides: dict, name: str, options: dict):
    import safe_envs  # noqa: F401  (registers the ids in worker processes)
    from wrappers.vector_filter import make_vector_filter

    venv = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **env_overrides)
    return make_vector_filter(venv, name, **options)


def _nominal(env, obs: np.ndarray, gain: float) -> np.ndarray:
    """u₀ = −k(z − s_g) (Example 5.1), bounded to 𝒰 as the plant would bound it."""
    base = env.unwrapped
    return np.clip(-gain * (obs - base.goal), base.safety_spec.input_bounds.lower, base.safety_spec.input_bounds.upper)


def run_chunk(key: dict, env_overrides: dict, gain: float) -> dict:
    """Trials [start, start + size) of one row: per trial max_t B(z_t); filter totals for the chunk."""
    env = _make(key["size"], env_overrides, key["cbf"], key["options"])
    seeds = [trial_seed(key["seed"], key["start"] + i) for i in range(key["size"])]
    obs, info = env.reset(seed=seeds)
    max_b = info["barrier"].copy()
    for _ in range(env.unwrapped.max_steps):
        obs, _, _, _, info = env.step(_nominal(env, obs, gain))
        np.maximum(max_b, info["barrier"], out=max_b)
    totals = info["safety_episode"]  # every trial ends on the last step (same horizon)
    eta = getattr(env.condition, "eta", None)
    return {
        "max_barrier": max_b.tolist(),
        "infeasible_steps": int(totals["infeasible_steps"].sum()),
        "interventions": int(totals["interventions"].sum()),
        "eta": None if eta is None else float(eta[0]),
    }


def _rows(cfg: dict) -> list[tuple[str, int, dict]]:
    """(cbf, row index, filter options) for every table row."""
    rows = []
    for i, r in enumerate(cfg["scbf_rows"]):
        rows.append(("s-cbf", i, {**cfg["filters"].get("s-cbf", {}), "alpha": r["alpha"], "beta": r["beta"]}))
    for i, r in enumerate(cfg["racbf_rows"]):
        gain = {"alpha": f"linear:{float(r['alpha'])}"} if "alpha" in r else {}
        rows.append(("ra-cbf", i, {**cfg["filters"].get("ra-cbf", {}), "rho_d": r["rho_d"], "gamma": cfg["gamma"], **gain}))
    return rows


def run(ctx: StudyContext) -> StudyResult:
    from wrappers.cbf.stochastic import racbf_tighter_than_scbf, scbf_risk_bound

    cfg = ctx.config
    n = ctx.n_trials(cfg["trials"])
    chunk = min(int(cfg["chunk"]), n)
    env_overrides = cfg.get("env", {})
    probe = gym.make(ENV_ID, disable_env_checker=True, **env_overrides).unwrapped
    horizon = float(probe.config["horizon"])
    gain = float(cfg["nominal_gain"])
    store = ctx.trial_store("trials.jsonl")
    rows, max_b_by_row = [], {}
    for cbf, index, options in _rows(cfg):
        keys = [
            {"cbf": cbf, "row": index, "seed": ctx.seed, "start": s, "size": min(chunk, n - s), "options": options}
            for s in range(0, n, chunk)
        ]
        fn = functools.partial(run_chunk, env_overrides=env_overrides, gain=gain)
        records = run_trials(keys, fn, store, workers=ctx.workers, desc=f"{cbf} row {index + 1}", unit="chunk")
        max_b = np.concatenate([np.asarray(r["max_barrier"]) for r in records])
        max_b_by_row[(cbf, index)] = max_b
        unsafe = int(np.sum(max_b >= 1.0))
        lo, hi = proportion_ci95(unsafe, len(max_b))
        if cbf == "s-cbf":
            theory = scbf_risk_bound(options["alpha"], options["beta"], cfg["gamma"], horizon, cfg["scbf_cases"])
            alpha, beta, eta = options["alpha"], options["beta"], None
        else:
            theory, beta, eta = float(options["rho_d"]), None, records[0]["eta"]
            alpha = cfg["racbf_rows"][index].get("alpha")  # the linear class-K gain of (5.12), when the row sets it
        rows.append(
            {
                "cbf": cbf,
                "theoretical_rho": float(theory),
                "measured_rho": unsafe / len(max_b),
                "measured_rho_ci95": [lo, hi],
                "alpha": alpha,
                "beta": beta,
                "gamma": float(cfg["gamma"]),
                "eta": eta,
                "T": horizon,
                "trials": int(len(max_b)),
                "unsafe_trials": unsafe,
                "within_bound": bool(lo <= theory),
                "mean_max_barrier": float(np.mean(max_b)),
                "infeasible_steps": int(sum(r["infeasible_steps"] for r in records)),
                "interventions": int(sum(r["interventions"] for r in records)),
            }
        )
    table = _tables(rows, n)
    eta = next((r["eta"] for r in rows if r["eta"] is not None), None)
    figures = [
        plot_setup(ctx.out_dir / "fig5_1_setup.png", cfg, env_overrides, gain),
        plot_max_barrier(ctx.out_dir / "fig5_2_max_barrier.png", max_b_by_row, cfg, rows),
    ]
    extra = {
        "noise_convention": probe.config["noise_convention"],
        "model_diffusion": probe.config["model_diffusion"],
    }
    if eta is not None:
        extra["condition_5_21_holds"] = racbf_tighter_than_scbf(eta, float(cfg["gamma"]), horizon)
    return StudyResult(rows=rows, table=table, trials=n * len(rows), figures=figures, extra=extra)


def _tables(rows: list[dict], n: int) -> str:
    def ci(r):
        return f"[{r['measured_rho_ci95'][0]:.5f}, {r['measured_rho_ci95'][1]:.5f}]"

    scbf = [dict(r, ci=ci(r)) for r in rows if r["cbf"] == "s-cbf"]
    racbf = [dict(r, ci=ci(r)) for r in rows if r["cbf"] == "ra-cbf"]
    t1 = format_table(
        scbf,
        [("theoretical_rho", "Theoretical ρ", ".3f"), ("measured_rho", "Measured ρ", ".5f"), ("ci", "95% CI", "s"),
         ("alpha", "α", ".1f"), ("beta", "β", ".2f"), ("gamma", "γ", ".2f"), ("T", "T", ".1f")],
        title=f"Table 5.1: Stochastic CBF Trials N = {n:,}",
    )
    t2 = format_table(
        racbf,
        [("theoretical_rho", "Predicted ρ", ".3f"), ("measured_rho", "Measured ρ", ".5f"), ("ci", "95% CI", "s"),
         ("gamma", "γ", ".2f"), ("eta", "η", ".4f"), ("alpha", "α (α(h) = αh)", "g")],
        title=f"Table 5.2: Risk-Aware CBF Trials N = {n:,}",
    )
    return "\n\n".join(table for table, table_rows in ((t1, scbf), (t2, racbf)) if table_rows)  # a config may select one table's rows


def plot_setup(path: Path, cfg: dict, env_overrides: dict, gain: float) -> Path:
    """Fig 5.1: safe set, goal, z₀, with sample paths under the first S-CBF and RA-CBF rows."""
    from safe_envs.scenarios.stochastic_robot import draw_scene

    fig, axes = new_figure(1, 1, size=(5.5, 5.5))
    ax = axes[0][0]
    colors = {"s-cbf": "tab:blue", "ra-cbf": "tab:red"}
    probe = gym.make(ENV_ID, disable_env_checker=True, **env_overrides).unwrapped
    draw_scene(ax, probe.config)
    first = {}
    for cbf, _index, options in _rows(cfg):
        first.setdefault(cbf, options)
    for cbf, options in first.items():
        env = _make(int(cfg["figure_paths"]), env_overrides, cbf, options)
        obs, _ = env.reset(seed=int(cfg["seed"]))
        path_xy = [obs]
        for _ in range(env.unwrapped.max_steps):
            obs, *_ = env.step(_nominal(env, obs, gain))
            path_xy.append(obs)
        path_xy = np.asarray(path_xy)
        for k in range(path_xy.shape[1]):
            ax.plot(path_xy[:, k, 0], path_xy[:, k, 1], color=colors[cbf], lw=0.6, alpha=0.6, label=cbf if k == 0 else None)
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title("Fig 5.1: mobile robot goal seeking with limited radio range")
    return save_figure(fig, path)


def plot_max_barrier(path: Path, max_b_by_row: dict, cfg: dict, rows: list[dict]) -> Path:
    """Fig 5.2: distribution of max_{0≤t≤T} B(z_t) over trials, RA-CBF vs S-CBF (the configured rows)."""
    fig, axes = new_figure(1, 1, size=(6.5, 4.0))
    ax = axes[0][0]
    bins = np.linspace(0.0, max(1.2, max(float(np.max(v)) for v in max_b_by_row.values())), 120)
    for cbf, color in (("ra-cbf", "tab:red"), ("s-cbf", "tab:blue")):
        index = int(cfg["figure_rows"][cbf])
        if (cbf, index) not in max_b_by_row:
            continue
        rho = [r for r in rows if r["cbf"] == cbf][index]["theoretical_rho"]
        ax.hist(max_b_by_row[(cbf, index)], bins=bins, color=color, alpha=0.55, label=f"{cbf.upper()} (ρ ≤ {rho:.3f})")
    ax.axvline(1.0, color="k", lw=1.0, ls="--", label="boundary B = 1")
    ax.set_xlabel("max over 0 ≤ t ≤ T of B(z_t)")
    ax.set_ylabel("trials")
    ax.set_title("Fig 5.2: maximum barrier value per trial")
    ax.legend(fontsize=8)
    return save_figure(fig, path)
