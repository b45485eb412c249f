"""``safe-envs reproduce shoot-the-gap`` — thesis §3.4.1, Table 3.1, Figs 3.1–3.4.

Every controller is a filter name run on ``ShootTheGap-v0`` with the zero nominal input, i.e. the
minimum-norm CLF-CBF-QP (3.60) with that filter's treatment of the unknown θ, once per regressor
(``full_rank`` Δ_F, ``rank_deficient`` Δ_D). Per run: reached the goal (and when), min h over the
run, safe (min h ≥ 0), QP feasibility, the parameter-estimation error and whether it settled
within the estimator's fixed-time bound T ((3.23) for BLA, (3.33) for PRO, warm-up included).

The estimation error is measured by the study (which may read the plant's θ*; the filters never
do) on the row space of Δ(x(t)): θ̃_R = Δ⁺Δθ̃, equal to θ̃ for the full-rank regressor and the part
Theorem 3.4 learns for the rank-deficient one. "Settled" = ‖θ̃_R‖∞ ≤ ``settle_tolerance`` from
some time on until the end of the run.

The robustness sweep (``sweep:``) goes beyond the thesis: N runs per controller and regressor with
x₀ drawn uniformly (safe) from a box and θ* uniformly from a box inside Θ (``theta_box``; None: Θ),
reporting success (goal reached safely) and safety rates with Wilson 95% intervals.
"""

from __future__ import annotations

import functools
from pathlib import Path

import gymnasium as gym
import numpy as np

from safe_envs.plotting import downsample, new_figure, save_figure
from safe_envs.studies.base import StudyContext, StudyResult, TrialStore, format_table, proportion_ci95, run_trials

ENV_ID = "safe_envs/ShootTheGap-v0"


def _has_theta(estimator) -> bool:
    return estimator is not None and not hasattr(estimator, "d_hat")


def simulate(env, seed: int, options: dict | None = None) -> dict:
    """Closed loop with the zero nominal input; arrays per step (index 0 = the initial state)."""
    from wrappers.filter import find_filter

    base = env.unwrapped
    filt = find_filter(env)
    estimator = filt.estimators[0] if filt is not None and filt.estimators else None
    _, info = env.reset(seed=seed, options=options)
    ts, xs, us, hs, status, thetas, goal = [base.t], [base.state], [], [min(info["constraints"].values())], [], [], []
    if _has_theta(estimator):
        thetas.append(estimator.theta_hat)
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(np.zeros(base.action_space.shape))
        done = terminated or truncated
        ts.append(base.t)
        xs.append(base.state)
        us.append(info["safety"]["u_safe"])
        status.append(info["safety"]["status"])
        hs.append(min(info["constraints"].values()))
        goal.append(info["goal_reached"])
        if _has_theta(estimator):
            thetas.append(estimator.theta_hat)
    return {
        "t": np.asarray(ts),
        "states": np.asarray(xs),
        "u": np.asarray(us),
        "h_min": np.asarray(hs),
        "status": status,
        "goal": np.asarray(goal, dtype=bool),
        "theta": np.asarray(thetas) if thetas else None,
        "estimator": estimator,
    }


def estimation_metrics(run: dict, model, theta_true: np.ndarray, tolerance: float) -> dict:
    """Row-space estimation error along the run, when it settled, and the estimator's bound T."""
    est, theta = run["estimator"], run["theta"]
    bound = getattr(est, "settling_time_bound", None)
    if theta is None:
        return {"final_theta_error": None, "settle_time": None, "fixed_time_bound": bound, "settled_before_bound": None, "row_error": None}
    deltas = model.regressor(run["states"])
    err = theta_true - theta
    row_err = np.einsum("kij,kj->ki", np.linalg.pinv(deltas) @ deltas, err)
    e_inf = np.max(np.abs(row_err), axis=1)
    outside = np.flatnonzero(e_inf > tolerance)
    if len(outside) == 0:
        settle = float(run["t"][0])
    elif outside[-1] == len(e_inf) - 1:
        settle = None
    else:
        settle = float(run["t"][outside[-1] + 1])
    return {
        "final_theta_error": float(e_inf[-1]),
        "settle_time": settle,
        "fixed_time_bound": bound,
        "settled_before_bound": None if bound is None else bool(settle is not None and settle <= bound),
        "row_error": e_inf,
    }


def _summary(run: dict) -> dict:
    reached = np.flatnonzero(run["goal"])
    h_min = float(run["h_min"].min())
    return {
        "reached_goal": bool(len(reached)),
        "reach_time": float(run["t"][reached[0] + 1]) if len(reached) else None,
        "min_h": h_min,
        "safe": bool(h_min >= 0.0),
        "feasible": all(s == "optimal" for s in run["status"]),
        "infeasible_steps": int(sum(s != "optimal" for s in run["status"])),
        "final_distance": float(np.linalg.norm(run["states"][-1])),
    }


def _make(key: dict, env_overrides: dict, filter_options: dict, extra_env: dict | None = None):
    import safe_envs  # noqa: F401  (registers ids in worker processes)
    from wrappers.registry import make_filter

    env = gym.make(ENV_ID, disable_env_checker=True, regressor=key["regressor"], **{**env_overrides, **(extra_env or {})})
    return make_filter(env, key["controller"], **filter_options.get(key["controller"], {}))


def run_one(key: dict, env_overrides: dict, filter_options: dict, traj_dir: str, settle_tolerance: float) -> dict:
    """One closed-loop run of the thesis study; saves its (thinned) trajectory for the figures."""
    env = _make(key, env_overrides, filter_options)
    base = env.unwrapped
    run = simulate(env, key.get("seed", 0))
    metrics = estimation_metrics(run, base.safety_spec.model, base.theta_true, settle_tolerance)
    idx = downsample(len(run["t"]))
    np.savez_compressed(
        Path(traj_dir) / f"{key['regressor']}_{key['controller']}.npz",
        t=run["t"][idx],
        states=run["states"][idx],
        u=run["u"][np.minimum(idx, len(run["u"]) - 1)],
        h_min=run["h_min"][idx],
        theta=run["theta"][idx] if run["theta"] is not None else np.zeros((0, 2)),
        theta_true=base.theta_true,
        bound=np.array([np.nan if metrics["fixed_time_bound"] is None else metrics["fixed_time_bound"]]),
    )
    est = run["estimator"]
    return {
        **_summary(run),
        **{k: v for k, v in metrics.items() if k != "row_error"},
        "assumption_violations": dict(getattr(est, "violations", {}) or {}),
    }


def _sample_case(rng: np.random.Generator, spec, box, theta_box) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = (np.asarray(b, float) for b in box)
    while True:
        x0 = rng.uniform(lo, hi)
        if min(float(c.value(0.0, x0)) for c in spec.constraints) > 0.05:
            break
    return x0, rng.uniform(theta_box.lower, theta_box.upper)


def run_sweep_one(key: dict, env_overrides: dict, filter_options: dict, box, theta_box, settle_tolerance: float) -> dict:
    """One randomized run: x₀ uniform (safe) in ``box``, θ* uniform in ``theta_box`` (None: Θ), from the key's seed."""
    import safe_envs  # noqa: F401
    from safe_envs.errors import SafeEnvsError
    from safe_envs.spec import InputBounds

    probe = gym.make(ENV_ID, disable_env_checker=True, regressor=key["regressor"], **env_overrides).unwrapped
    rng = np.random.default_rng([key["seed"], key["run"]])
    theta_set = probe.safety_spec.parameter_bounds if theta_box is None else InputBounds(*(np.asarray(b, float) for b in theta_box))
    x0, theta_true = _sample_case(rng, probe.safety_spec, box, theta_set)
    env = _make(key, env_overrides, filter_options, {"initial_state": x0.tolist(), "theta_true": theta_true.tolist()})
    try:
        run = simulate(env, key["seed"])
    except SafeEnvsError as exc:  # e.g. an assumption of the method fails for this x₀
        return {"x0": x0.tolist(), "theta_true": theta_true.tolist(), "error": f"{type(exc).__name__}: {exc}", "reached_goal": False, "safe": None}
    metrics = estimation_metrics(run, env.unwrapped.safety_spec.model, theta_true, settle_tolerance)
    return {"x0": x0.tolist(), "theta_true": theta_true.tolist(), "error": None, **_summary(run), "settled_before_bound": metrics["settled_before_bound"]}


def run(ctx: StudyContext) -> StudyResult:
    cfg = ctx.config
    traj_dir = ctx.out_dir / "trajectories"
    traj_dir.mkdir(parents=True, exist_ok=True)
    env_over, filt_opts = cfg.get("env", {}), cfg.get("filters", {})
    tol = float(cfg.get("settle_tolerance", 0.01))
    keys = [{"regressor": r, "controller": c, "seed": ctx.seed} for r in cfg["regressors"] for c in cfg["controllers"]]
    fn = functools.partial(run_one, env_overrides=env_over, filter_options=filt_opts, traj_dir=str(traj_dir), settle_tolerance=tol)
    records = run_trials(keys, fn, TrialStore(ctx.out_dir / "trials.jsonl"), workers=ctx.workers, desc="shoot-the-gap")
    rows = [
        {"regressor": r["key"]["regressor"], "controller": r["key"]["controller"], **{k: v for k, v in r.items() if k != "key"}}
        for r in records
    ]
    table = format_table(
        rows,
        [
            ("regressor", "Regressor", "s"),
            ("controller", "Controller", "s"),
            ("reached_goal", "Reached goal", ""),
            ("reach_time", "Time [s]", ".2f"),
            ("min_h", "min h", ".4f"),
            ("safe", "Safe", ""),
            ("feasible", "QP feasible", ""),
            ("final_theta_error", "|θ̃_R|∞ end", ".2e"),
            ("settle_time", "settled [s]", ".3f"),
            ("fixed_time_bound", "bound T [s]", ".3f"),
            ("settled_before_bound", "settled ≤ T", ""),
        ],
        title="Shoot the Gap (thesis §3.4.1): CLF-CBF-QP (3.60) per controller",
    )
    figures = [plot_setup(ctx.out_dir / "fig3_1_setup.png", records, traj_dir)]
    for regressor, number in (("full_rank", "3_2"), ("rank_deficient", "3_3")):
        if regressor in cfg["regressors"]:
            figures.append(plot_runs(ctx.out_dir / f"fig{number}_{regressor}.png", regressor, cfg["controllers"], traj_dir))
    figures.append(plot_estimates(ctx.out_dir / "fig3_4_estimates.png", cfg["regressors"], cfg["controllers"], traj_dir))
    extra = {}
    sweep = cfg.get("sweep")
    if sweep and ctx.n_trials(sweep["runs"]) > 0:
        sweep_rows, sweep_table = run_robustness_sweep(ctx, sweep, env_over, filt_opts, tol)
        extra["sweep"] = sweep_rows
        table = table + "\n\n" + sweep_table
    return StudyResult(rows=rows, table=table, trials=len(records), figures=figures, extra=extra)


def run_robustness_sweep(ctx: StudyContext, sweep: dict, env_over: dict, filt_opts: dict, tol: float):
    n = ctx.n_trials(sweep["runs"])
    regressors = sweep.get("regressors", ctx.config["regressors"])
    controllers = sweep.get("controllers", ctx.config["controllers"])
    keys = [
        {"sweep": True, "regressor": r, "controller": c, "seed": ctx.seed, "run": i}
        for r in regressors
        for c in controllers
        for i in range(n)
    ]
    fn = functools.partial(
        run_sweep_one, env_overrides={**env_over, **sweep.get("env", {})}, filter_options=filt_opts, box=sweep["initial_state_box"], theta_box=sweep.get("theta_box"), settle_tolerance=tol
    )
    records = run_trials(keys, fn, TrialStore(ctx.out_dir / "sweep_trials.jsonl"), workers=ctx.workers, desc="robustness sweep")
    rows = []
    for r in regressors:
        for c in controllers:
            recs = [rec for rec in records if rec["key"]["regressor"] == r and rec["key"]["controller"] == c]
            success = sum(bool(rec["reached_goal"]) and bool(rec["safe"]) for rec in recs)
            safe = sum(bool(rec["safe"]) for rec in recs)
            rows.append(
                {
                    "regressor": r,
                    "controller": c,
                    "runs": len(recs),
                    "success_rate": success / len(recs),
                    "success_ci95": proportion_ci95(success, len(recs)),
                    "safety_rate": safe / len(recs),
                    "safety_ci95": proportion_ci95(safe, len(recs)),
                    "errors": sum(rec["error"] is not None for rec in recs),
                }
            )
    table = format_table(
        rows,
        [
            ("regressor", "Regressor", "s"),
            ("controller", "Controller", "s"),
            ("runs", "N", "d"),
            ("success_rate", "success", ".2f"),
            ("safety_rate", "safe", ".2f"),
            ("errors", "errors", "d"),
        ],
        title=f"Robustness sweep (beyond the thesis): random safe x₀ in {sweep['initial_state_box']}, θ* in {sweep.get('theta_box') or 'Θ'}, {n} runs each",
    )
    return rows, table


def _scene(ax) -> None:
    from matplotlib.patches import Ellipse

    env = gym.make(ENV_ID, disable_env_checker=True).unwrapped
    a1, a2 = env.config["ellipse_axes"]
    for center in env.config["ellipse_centers"]:
        ax.add_patch(Ellipse(center, 2 * a1, 2 * a2, color="0.7", zorder=0))
    ax.plot(*env.config["initial_state"], "ks", label="start")
    ax.plot(*env.config["goal"], "g*", ms=12, label="goal")


def plot_setup(path: Path, records, traj_dir: Path) -> Path:
    """Fig 3.1: the problem setup, with every run's path (the 0.02 m gap is at (1, −1))."""
    fig, axes = new_figure(1, 2, size=(10, 4.5))
    for ax, (xlim, ylim) in zip(axes[0], (((-1, 3.5), (-3.5, 1.5)), ((0.9, 1.1), (-1.06, -0.94)))):
        _scene(ax)
        for rec in records:
            k = rec["key"]
            data = np.load(traj_dir / f"{k['regressor']}_{k['controller']}.npz")
            ax.plot(data["states"][:, 0], data["states"][:, 1], lw=1, label=f"{k['controller']} ({k['regressor']})")
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    axes[0][0].set_title("Shoot the Gap: setup and paths")
    axes[0][1].set_title("zoom on the 0.02 m gap")
    axes[0][0].legend(fontsize=6)
    return save_figure(fig, path)


def plot_runs(path: Path, regressor: str, controllers, traj_dir: Path) -> Path:
    """Figs 3.2 / 3.3: (a) states, (b) control inputs, (c) minimum CBF value, per controller."""
    fig, axes = new_figure(1, 3, size=(15, 4.2))
    ax_x, ax_u, ax_h = axes[0]
    for name in controllers:
        data = np.load(traj_dir / f"{regressor}_{name}.npz")
        line = ax_x.plot(data["t"], data["states"][:, 0], lw=1.2, label=f"{name} x")[0]
        ax_x.plot(data["t"], data["states"][:, 1], lw=1.2, ls="--", color=line.get_color(), label=f"{name} y")
        ax_u.plot(data["t"], data["u"][:, 0], lw=1.0, color=line.get_color(), label=f"{name} u_x")
        ax_u.plot(data["t"], data["u"][:, 1], lw=1.0, ls="--", color=line.get_color(), label=f"{name} u_y")
        ax_h.plot(data["t"], data["h_min"], lw=1.2, color=line.get_color(), label=name)
    ax_h.axhline(0.0, color="k", lw=0.8)
    for ax, title in ((ax_x, "(a) states"), (ax_u, "(b) control inputs"), (ax_h, "(c) minimum CBF value")):
        ax.set_title(title)
        ax.set_xlabel("t [s]")
        ax.legend(fontsize=6)
    fig.suptitle(f"Shoot the Gap, {regressor.replace('_', '-')} regressor")
    return save_figure(fig, path)


def plot_estimates(path: Path, regressors, controllers, traj_dir: Path) -> Path:
    """Fig 3.4: θ̂ against θ* per regressor, with each estimator's fixed-time bound T marked."""
    fig, axes = new_figure(1, len(regressors), size=(6.5 * len(regressors), 4.2))
    for ax, regressor in zip(axes[0], regressors):
        theta_true = None
        for name in controllers:
            data = np.load(traj_dir / f"{regressor}_{name}.npz")
            theta_true = data["theta_true"]
            if len(data["theta"]) == 0:
                continue
            n = min(len(data["t"]), len(data["theta"]))
            line = ax.plot(data["t"][:n], data["theta"][:n, 0], lw=1.2, label=f"{name} θ̂₁")[0]
            ax.plot(data["t"][:n], data["theta"][:n, 1], lw=1.2, ls="--", color=line.get_color(), label=f"{name} θ̂₂")
            if np.isfinite(data["bound"][0]):
                ax.axvline(data["bound"][0], color=line.get_color(), lw=0.8, ls=":", label=f"{name} bound T")
        for j, value in enumerate(theta_true):
            ax.axhline(value, color="k", lw=1.0, ls="-" if j == 0 else "--", label=f"θ*_{j + 1}")
        ax.set_xscale("symlog", linthresh=0.01)  # the estimators settle in ms, the run lasts seconds
        ax.set_xlim(left=0.0)
        ax.set_ylim(-11, 11)
        ax.set_xlabel("t [s] (symlog)")
        ax.set_title(f"({'ab'[list(regressors).index(regressor)]}) {regressor.replace('_', '-')} regressor")
        ax.legend(fontsize=6, ncol=2)
    fig.suptitle("Shoot the Gap: parameter estimates θ̂ and θ*")
    return save_figure(fig, path)
