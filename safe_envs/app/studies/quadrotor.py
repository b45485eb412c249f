"""``safe-envs reproduce quadrotor`` — thesis §3.4.2 (Figs 3.5–3.8) and §4.4.1 (SP-WG).

Each run is the ``quadrotor-tracker`` nominal (with the adaptive drag feed-forward when the
filter has an estimator) behind a filter on ``QuadrotorLemniscate-v0``, named in the config:

* SP-CW — ``sp-cbf`` (3.62) with the state-predictor estimator, constant wind;
* 0-CW — ``sp-cbf`` with ``adaptation: none`` (Ĉ_d ≡ 0), constant wind;
* SP-WG — ``sp-cbf`` under gusts (4.54);
* the ``robust-cbf`` (4.30) baseline, and any further run the config lists.

Per run: min h₁, min h₂, RMS horizontal tracking error after the lemniscate starts, QP
feasibility, ‖Ĉ_d − C_d‖∞ at the end, the settling time of Ĉ_d and the bound it is compared with:
(3.33) + T_w for constant wind ("settled" = ‖Ĉ_d − C_d‖∞ ≤ ``settle_tolerance`` from then on);
Theorem 4.1's T (4.17) + T_w and neighbourhood D = {V ≤ 1} for gusts (V = ½C̃_dᵀΓ⁻¹C̃_d). For gust
runs the study measures the thesis's Υ (a bound on the regression disturbance: ‖ξ‖ ≤ sup‖d‖/k_e
for the predictor error ξ̇ = −k_eξ + d), σ̲(W) after T_w, Y (4.21) and the gain premise
λ_min(Γ) ≥ 2(Υ/σ̲)². The study reads the plant's truth (C_d, d) to score; the filters never do.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import gymnasium as gym
import numpy as np

from safe_envs.app.plotting import downsample, new_figure, save_figure
from safe_envs.app.studies.base import StudyContext, StudyResult, format_table, run_trials

ENV_ID = "safe_envs/QuadrotorLemniscate-v0"


def _make(run_cfg: dict, env_overrides: dict):
    import safe_envs  # noqa: F401  (registers ids in worker processes)
    from agents.registry import make_agent
    from wrappers.registry import make_filter

    env = gym.make(ENV_ID, disable_env_checker=True, **{**env_overrides, **run_cfg.get("env", {})})
    env = make_filter(env, run_cfg["filter"], **run_cfg.get("options", {}))
    return env, make_agent(None, env)


def simulate(env, agent, seed: int, sigma_every: int = 100) -> dict:
    """The closed loop; per step (index 0 = initial): t, χ, u, h₁, h₂, Ĉ_d, η, tracking error,
    the gust disturbance ‖d‖ (gust runs only) and (every ``sigma_every`` steps) σ̲(W) of the SP estimator."""
    from wrappers.estimators.fixed_time import smallest_nonzero_singular_value
    from wrappers.filter import find_filter

    base = env.unwrapped
    filt = find_filter(env)
    est = filt.estimators[0] if filt is not None and filt.estimators else None
    _, info = env.reset(seed=seed)
    agent.reset()
    model = base.safety_spec.model
    gusts = base.config["wind"] == "gusts"
    rec = {k: [] for k in ("t", "x", "u", "h1", "h2", "theta", "eta", "err", "tracking", "d", "d_ratio", "sigma_t", "sigma", "status")}

    def log(info, u):
        rec["t"].append(base.t)
        rec["x"].append(base.state)
        rec["h1"].append(info["constraints"]["altitude"])
        rec["h2"].append(info["constraints"]["attitude"])
        rec["err"].append(info["tracking_error"])
        rec["tracking"].append(info["tracking"])
        if est is not None:
            rec["theta"].append(est.theta_hat)
            rec["eta"].append(float(np.max(est.error_bound(base.t))))

    log(info, None)
    k = 0
    done = False
    while not done:
        x = base.state
        u_nom = agent.act(x, base.t)
        _, _, terminated, truncated, info = env.step(u_nom)
        done = terminated or truncated
        u = info["safety"]["u_safe"]
        rec["u"].append(u)
        rec["status"].append(info["safety"]["status"])
        # the gust disturbance d = χ̇_true − (f + g u + Δ C_d*) (scoring only; identically 0 for constant wind)
        if gusts:
            known = model.f(x) + model.g(x) @ u + model.regressor(x) @ base.drag_true
            d = base.state_derivative - known
            rec["d"].append(float(np.linalg.norm(d)))
            # against the a-priori bound C(χ) of robust-cbf's gust_bound (docs/quadrotor.md §Gusts)
            rec["d_ratio"].append(float(np.max(np.abs(d[3:6]) / base.gust_disturbance_bound(x)[3:6])))
        if est is not None and hasattr(est, "regressor_filter") and k % sigma_every == 0:
            rec["sigma_t"].append(base.t)
            rec["sigma"].append(smallest_nonzero_singular_value(est.regressor_filter))
        log(info, u)
        k += 1
    out = {key: np.asarray(v) for key, v in rec.items() if key != "status"}
    out["status"] = rec["status"]
    out["estimator"] = est
    return out


def _settle_time(t: np.ndarray, err: np.ndarray, tol: float) -> float | None:
    """First time from which err ≤ tol until the end (None: never)."""
    outside = np.flatnonzero(err > tol)
    if len(outside) == 0:
        return float(t[0])
    if outside[-1] == len(err) - 1:
        return None
    return float(t[outside[-1] + 1])


def run_one(key: dict, runs: dict, env_overrides: dict, traj_dir: str, settle_tolerance: float) -> dict:
    """One run of the study; saves its thinned trajectory for the figures."""
    run_cfg = runs[key["run"]]
    env, agent = _make(run_cfg, env_overrides)
    base = env.unwrapped
    sim = simulate(env, agent, key["seed"])
    est = sim["estimator"]
    tracking = sim["tracking"].astype(bool)
    rms = float(np.sqrt(np.mean(sim["err"][tracking] ** 2))) if tracking.any() else None
    result = {
        "controller": run_cfg["filter"],
        "label": key["run"],
        "wind": base.config["wind"],
        "min_h1": float(sim["h1"].min()),
        "min_h2": float(sim["h2"].min()),
        "safe": bool(min(sim["h1"].min(), sim["h2"].min()) >= 0.0),
        "rms_tracking_error": rms,
        "feasible": all(s == "optimal" for s in sim["status"]),
        "infeasible_steps": int(sum(s != "optimal" for s in sim["status"])),
        "adaptive": bool(est is not None and hasattr(est, "settling_time_bound")),
    }
    if len(sim["d_ratio"]):
        result["gust_bound_ratio"] = float(sim["d_ratio"].max())  # max_t,i |d_a,i|/C_i(χ) ≤ 1
    truth = base.drag_true
    bound = None
    if result["adaptive"]:
        cd_err = np.max(np.abs(sim["theta"] - truth), axis=1)
        settle = _settle_time(sim["t"], cd_err, settle_tolerance)
        result.update(final_cd=sim["theta"][-1].tolist(), final_cd_error=float(cd_err[-1]), settle_time=settle)
        warm = est.t0 + est.warmup
        after = sim["sigma_t"] >= warm
        sigma_run = float(sim["sigma"][after].min()) if after.any() else None
        result["sigma_min_measured"] = sigma_run
        result["lambda_min_gamma"] = float(np.min(est.gamma_diag))
        if base.config["wind"] == "constant":
            bound = est.settling_time_bound
            result["bound_kind"] = "(3.33) + T_w"
            result["settled_before_bound"] = bool(settle is not None and settle <= bound)
        else:
            upsilon = float(sim["d"].max()) / est.k_e
            robust = est.robust_bound(upsilon)
            bound = warm + robust.settling_time
            V = 0.5 * np.sum((sim["theta"] - truth) ** 2 / est.gamma_diag, axis=1)
            inside = _settle_time(sim["t"], V, 1.0)
            result.update(
                bound_kind="Thm 4.1 (4.17) + T_w",
                upsilon=upsilon,
                Y=robust.critical_perturbation,
                global_region=robust.global_attraction,
                gamma_required=2.0 * (upsilon / sigma_run) ** 2 if sigma_run else None,
                neighbourhood_radius=robust.radius,
                settled_before_bound=bool(inside is not None and inside <= bound),
                max_cd_error_after_bound=float(cd_err[sim["t"] >= bound].max()) if np.any(sim["t"] >= bound) else None,
            )
        result["fixed_time_bound"] = bound
    idx = downsample(len(sim["t"]))
    np.savez_compressed(
        Path(traj_dir) / f"{key['run']}.npz",
        t=sim["t"][idx],
        x=sim["x"][idx],
        u=sim["u"][np.minimum(idx, len(sim["u"]) - 1)],
        h1=sim["h1"][idx],
        h2=sim["h2"][idx],
        theta=sim["theta"][idx] if len(sim["theta"]) else np.zeros((0, 3)),
        eta=sim["eta"][idx] if len(sim["eta"]) else np.zeros(0),
        truth=truth,
        bound=np.array([np.nan if bound is None else bound]),
        reference=np.array([base.reference.amplitude, base.reference.omega]),
    )
    return result


def run(ctx: StudyContext) -> StudyResult:
    cfg = ctx.config
    traj_dir = ctx.out_dir / "trajectories"
    traj_dir.mkdir(parents=True, exist_ok=True)
    runs = cfg["runs"]
    keys = [{"run": name, "seed": ctx.seed} for name in runs]
    fn = functools.partial(run_one, runs=runs, env_overrides=cfg.get("env", {}), traj_dir=str(traj_dir), settle_tolerance=float(cfg["settle_tolerance"]))
    records = run_trials(keys, fn, ctx.trial_store("trials.jsonl"), workers=ctx.workers, desc="quadrotor", unit="run")
    rows = [{k: v for k, v in r.items() if k != "key"} for r in records]
    table = format_table(
        rows,
        [
            ("label", "Run", "s"),
            ("controller", "Filter", "s"),
            ("wind", "Wind", "s"),
            ("min_h1", "min h1", ".4f"),
            ("min_h2", "min h2", ".4f"),
            ("rms_tracking_error", "RMS track [m]", ".3f"),
            ("final_cd_error", "|C̃d|∞ end", ".2e"),
            ("settle_time", "settled [s]", ".3f"),
            ("fixed_time_bound", "bound T [s]", ".3f"),
            ("settled_before_bound", "settled ≤ T", ""),
            ("feasible", "feasible", ""),
            ("infeasible_steps", "infeas.", "d"),
        ],
        title="Quadrotor lemniscate (thesis §3.4.2, §4.4.1)",
    )
    gusts = [r for r in rows if r.get("upsilon") is not None]
    if gusts:
        table += "\n\n" + format_table(
            gusts,
            [
                ("label", "Run", "s"),
                ("upsilon", "Υ (ours)", ".3f"),
                ("Y", "Y (4.21)", ".3f"),
                ("sigma_min_measured", "σ̲(W) t≥T_w", ".3f"),
                ("lambda_min_gamma", "λ_min(Γ)", ".2f"),
                ("gamma_required", "2(Υ/σ̲)²", ".2f"),
                ("max_cd_error_after_bound", "|C̃d|∞ after T", ".3f"),
            ],
            title="Theorem 4.1 under gusts (thesis: Υ = 0.69, Y = 3.65, σ̲ ≥ 0.19, λ_min(Γ) = 63.16 > 26.36)",
        )
    names = list(runs)
    figures = [
        plot_estimates(ctx.out_dir / "fig3_5_drag_estimates.png", names, traj_dir),
        plot_paths(ctx.out_dir / "fig3_6_xy_paths.png", names, traj_dir),
        plot_barriers(ctx.out_dir / "fig3_7_barriers.png", names, traj_dir),
        plot_inputs(ctx.out_dir / "fig3_8_inputs.png", names, traj_dir),
    ]
    return StudyResult(rows=rows, table=table, trials=len(records), figures=figures)


def _colors(names) -> dict:
    return {name: f"C{i % 10}" for i, name in enumerate(names)}


def _load(traj_dir: Path, name: str):
    return np.load(Path(traj_dir) / f"{name}.npz")


def plot_estimates(path: Path, names, traj_dir: Path) -> Path:
    """Fig 3.5: Ĉ_x, Ĉ_y, Ĉ_z against C_d (black) for every adaptive run, its bound T dotted."""
    fig, axes = new_figure(1, 3, size=(13, 3.8))
    colors = _colors(names)
    for name in names:
        data = _load(traj_dir, name)
        if len(data["theta"]) == 0:
            continue
        for j, ax in enumerate(axes[0]):
            ax.plot(data["t"], data["theta"][:, j], color=colors[name], lw=1.2, label=name)
            if np.isfinite(data["bound"][0]):
                ax.axvline(data["bound"][0], color=colors[name], ls=":", lw=1.0)
    truth = _load(traj_dir, names[0])["truth"]
    for j, ax in enumerate(axes[0]):
        ax.axhline(truth[j], color="k", lw=1.0)
        ax.set_xscale("symlog", linthresh=0.1)
        ax.set_xlabel("t [s] (symlog, linear below 0.1 s)")
        ax.set_title(f"Ĉ_{'xyz'[j]} (true {truth[j]:g}, black; dotted: bound T)")
    axes[0][0].legend(fontsize=8)
    fig.suptitle("Fig 3.5: drag-coefficient estimates")
    return save_figure(fig, path)


def plot_paths(path: Path, names, traj_dir: Path) -> Path:
    """Fig 3.6: XY paths against the reference lemniscate (RT)."""
    fig, axes = new_figure(1, 1, size=(6.5, 5.5))
    ax = axes[0][0]
    colors = _colors(names)
    A, w = _load(traj_dir, names[0])["reference"]
    s = np.linspace(0.0, 2 * math.pi / w, 400)
    ax.plot(A * np.sin(w * s), A * np.sin(w * s) * np.cos(w * s), "k--", lw=1.2, label="RT")
    for name in names:
        data = _load(traj_dir, name)
        ax.plot(data["x"][:, 0], data["x"][:, 1], color=colors[name], lw=1.0, label=name)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=8)
    ax.set_title("Fig 3.6: XY trajectories and the reference (RT)")
    return save_figure(fig, path)


def plot_barriers(path: Path, names, traj_dir: Path) -> Path:
    """Fig 3.7: h₁ (altitude) and h₂ (attitude) over time."""
    fig, axes = new_figure(1, 2, size=(12, 3.8))
    colors = _colors(names)
    for name in names:
        data = _load(traj_dir, name)
        axes[0][0].plot(data["t"], data["h1"], color=colors[name], lw=1.0, label=name)
        axes[0][1].plot(data["t"], data["h2"], color=colors[name], lw=1.0, label=name)
    for ax, title in zip(axes[0], ("h₁ altitude (3.63)", "h₂ attitude (3.64)")):
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlabel("t [s]")
        ax.set_title(title)
    axes[0][0].legend(fontsize=8)
    fig.suptitle("Fig 3.7: barrier values")
    return save_figure(fig, path)


def plot_inputs(path: Path, names, traj_dir: Path) -> Path:
    """Fig 3.8: thrust F and torques τφ, τθ, τψ over time."""
    fig, axes = new_figure(2, 2, size=(12, 6.5))
    colors = _colors(names)
    labels = ("F [N]", "τφ [N m]", "τθ [N m]", "τψ [N m]")
    for name in names:
        data = _load(traj_dir, name)
        for j in range(4):
            axes[j // 2][j % 2].plot(data["t"], data["u"][:, j], color=colors[name], lw=0.8, label=name)
    for j in range(4):
        ax = axes[j // 2][j % 2]
        ax.set_title(labels[j])
        ax.set_xlabel("t [s]")
    axes[0][0].legend(fontsize=8)
    fig.suptitle("Fig 3.8: control inputs")
    return save_figure(fig, path)
