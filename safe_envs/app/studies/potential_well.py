"""``safe-envs reproduce potential-well`` — thesis §6.4.1.1, Figs 6.3–6.4.

The C-CBF-QP (6.46) with the predictor–corrector weight adaptation (6.35) on the 1-D system (6.54),
α(H) = γH³ for γ ∈ {0.01, 0.1, 1.0} and references x* = 4 sin(2πt/5 + θ), θ ∈ {0, π}: six trials
per *variant*. The variant ``thesis`` is the scenario's published gains (§6.4.1.1: P = 100I,
w(0) = 2.38, w ∈ [0.01, 50]); further variants (config ``variants``) override ``c-cbf`` options
and are reported as such. Per trial: min h₁, min h₂, whether every QP was feasible, the largest
b_{2c+1} (≤ 0 is Theorem 6.3's premise), the tracking RMS and whether the state fell into a well.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from safe_envs.app.plotting import new_figure, save_figure
from safe_envs.app.studies.base import StudyContext, StudyResult, format_table, run_trials
from safe_envs.app.studies.consolidated_runs import feasibility, make_filtered, record_run, save_run

ENV_ID = "safe_envs/PotentialWell-v0"


def run_one(key: dict, env_overrides: dict, variants: dict, traj_dir: str, abort_box: float) -> dict:
    opts = {**variants[key["variant"]], "alpha": f"cubic:{key['gamma']}"}
    env = make_filtered(ENV_ID, {**env_overrides, "reference_phase": key["theta"]}, "c-cbf", opts)
    run = record_run(env, key["seed"], abort_box)
    save_run(f"{traj_dir}/{key['variant']}_g{key['gamma']}_th{key['theta']:.3f}.npz", run)
    base = env.unwrapped
    ref = np.array([base.reference(s) for s in run["t"]])
    h = run["h"]
    return {
        "min_h1": float(h[:, 0].min()),
        "min_h2": float(h[:, 1].min()),
        "safe": bool(h.min() >= 0.0) and run["aborted_at"] is None,
        "entered_well": bool(np.any(np.abs(run["x"][:, 0]) > float(base.config["well_position"]))),
        "aborted_at": run["aborted_at"],
        "max_b": float(np.nanmax(run["b"])) if len(run["b"]) else None,
        "min_H": float(np.min(run["H"])) if len(run["H"]) else None,
        "tracking_rms": float(np.sqrt(np.mean((run["x"][:, 0] - ref) ** 2))),
        **feasibility(run),
    }


def _figures(ctx: StudyContext, rows: list[dict], traj_dir, variants) -> list:
    paths = []
    for variant in variants:
        sel = [r for r in rows if r["variant"] == variant]
        fig, ax = new_figure(1, 2, size=(12.0, 4.0))
        fig4, ax4 = new_figure(1, 2, size=(12.0, 4.0))
        for r in sel:
            d = np.load(f"{traj_dir}/{variant}_g{r['gamma']}_th{r['theta']:.3f}.npz")
            label = f"γ={r['gamma']}, θ={'π' if r['theta'] else '0'}"
            ax[0, 0].plot(d["t"], d["x"][:, 0], label=label)
            ax[0, 1].plot(d["t"][1:], d["u"][:, 0], label=label)
            for i in range(d["w"].shape[1] if d["w"].size else 0):
                ax4[0, 0].plot(d["t"][1:], d["w"][:, i], label=f"w{i + 1} {label}", lw=1)
            ax4[0, 1].plot(d["t"][1:], d["H"], "--", lw=1, label=f"H {label}")
            ax4[0, 1].plot(d["t"][1:], d["b"], ":", lw=1, label=f"b₅ {label}")
        t = np.linspace(0, float(d["t"][-1]), 400)
        for th in sorted({r["theta"] for r in sel}):
            ax[0, 0].plot(t, 4 * np.sin(2 * math.pi * t / 5 + th), "k:", lw=0.7)
        for y in (2.0, -2.0):
            ax[0, 0].axhline(y, color="r", lw=0.8)
        for y in (1.5616, -1.5616):
            ax[0, 0].axhline(y, color="r", lw=0.6, ls="--")
        ax[0, 0].set_ylim(-4.2, 4.2)
        ax[0, 0].set(xlabel="t [s]", ylabel="x", title="Fig 6.3a state (wells dashed)")
        ax[0, 1].set(xlabel="t [s]", ylabel="u", title="Fig 6.3b control")
        ax[0, 0].legend(fontsize=6)
        ax4[0, 0].set(xlabel="t [s]", ylabel="w", title="Fig 6.4a weights")
        ax4[0, 1].axhline(0.0, color="k", lw=0.8)
        ax4[0, 1].set(xlabel="t [s]", title="Fig 6.4b H (dashed), b_{2c+1} (dotted)")
        ax4[0, 0].legend(fontsize=5)
        ax4[0, 1].legend(fontsize=5)
        paths.append(save_figure(fig, ctx.out_dir / f"fig6_3_{variant}.png"))
        paths.append(save_figure(fig4, ctx.out_dir / f"fig6_4_{variant}.png"))
    return paths


def run(ctx: StudyContext) -> StudyResult:
    cfg = ctx.config
    traj_dir = ctx.out_dir / "trajectories"
    traj_dir.mkdir(parents=True, exist_ok=True)
    variants = {"thesis": {}, **(cfg.get("variants") or {})}
    keys = [
        {"variant": v, "theta": float(th), "gamma": float(g), "seed": ctx.seed}
        for v in variants for th in cfg["thetas"] for g in cfg["gammas"]
    ]
    fn = functools.partial(run_one, env_overrides=cfg.get("env", {}), variants=variants, traj_dir=str(traj_dir), abort_box=float(cfg["abort_box"]))
    records = run_trials(keys, fn, ctx.trial_store("trials.jsonl"), workers=ctx.workers, desc="potential-well")
    rows = [{**r["key"], **{k: v for k, v in r.items() if k != "key"}} for r in records]
    for r in rows:
        r["trial"] = f"{r['variant']} γ={r['gamma']} θ={'π' if r['theta'] else '0'}"
    table = format_table(
        rows,
        [
            ("trial", "Trial", "s"),
            ("min_h1", "min h1", ".4f"),
            ("min_h2", "min h2", ".4f"),
            ("safe", "Safe", ""),
            ("feasible", "Feasible", ""),
            ("feasible_steps", "feasible steps", "d"),
            ("steps", "steps", "d"),
            ("max_b", "max b_{2c+1}", ".3g"),
            ("min_H", "min H", ".3f"),
            ("tracking_rms", "tracking RMS", ".3f"),
            ("aborted_at", "left [-3,3] at", ".2f"),
        ],
        title="Thesis §6.4.1.1: C-CBF-QP on the 1-D potential-well system",
    )
    return StudyResult(rows=rows, table=table, trials=len(rows), figures=_figures(ctx, rows, traj_dir, variants))
