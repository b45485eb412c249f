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

from safe_envs.app.plotting import downsample, new_figure, save_figure
from safe_envs.app.studies.base import StudyContext, StudyResult, format_table, proportion_ci95, run_trials, trial_seed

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
    rng = np.random.default_rng(trial_seed(key["seed"], key["run"]))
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
    records = run_trials(keys, fn, ctx.trial_store("trials.jsonl"), workers=ctx.workers, desc="shoot-the-gap")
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
    figures = [plot_setup(ctx.out_dir / "fig3_1_setup.png", records, cfg["controllers"], traj_dir)]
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
    records = run_trials(keys, fn, ctx.trial_store("sweep_trials.jsonl"), workers=ctx.workers, desc="robustness sweep")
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
    ax.plot(*env.config["initial_state"], "ks")
    ax.plot(*env.config["goal"], "g*", ms=12)


def _colors(controllers) -> dict:
    """One colour per controller, the same in every figure."""
    return {name: f"C{i % 10}" for i, name in enumerate(controllers)}


_REGRESSOR_STYLE = {"full_rank": "-", "rank_deficient": "--"}


def _style_key(fig, colors: dict, styles: dict[str, str], title: str) -> None:
    """One figure legend outside the axes: a colour per controller, then the line-style key."""
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=c, lw=2) for c in colors.values()]
    handles += [Line2D([], [], color="k", ls=ls, lw=1.2) for ls in styles.values()]
    fig.legend(handles, [*colors, *styles], loc="outside right center", fontsize=8, title=title, title_fontsize=8)


def plot_setup(path: Path, records, controllers, traj_dir: Path) -> Path:
    """Fig 3.1: the problem setup, with every run's path (the 0.02 m gap is at (1, −1))."""
    fig, axes = new_figure(1, 2, size=(11, 4.6))
    colors = _colors(controllers)
    for ax, (xlim, ylim) in zip(axes[0], (((-1, 3.5), (-3.5, 1.5)), ((0.9, 1.1), (-1.06, -0.94)))):
        _scene(ax)
        for rec in records:
            k = rec["key"]
            data = np.load(traj_dir / f"{k['regressor']}_{k['controller']}.npz")
            ax.plot(data["states"][:, 0], data["states"][:, 1], lw=1.1, color=colors[k["controller"]], ls=_REGRESSOR_STYLE[k["regressor"]])
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    axes[0][0].set_title("Shoot the Gap: setup and paths (■ start, ★ goal)")
    axes[0][1].set_title("zoom on the 0.02 m gap")
    _style_key(fig, colors, {r.replace("_", "-"): ls for r, ls in _REGRESSOR_STYLE.items()}, "controller / regressor")
    return save_figure(fig, path)


def plot_runs(path: Path, regressor: str, controllers, traj_dir: Path) -> Path:
    """Figs 3.2 / 3.3: (a) states, (b) control inputs (one panel per controller, so that one
    chattering input does not hide the others), (c) minimum CBF value (symlog: the approach to 0
    and any violation stay visible next to h ≈ 1)."""
    n = len(controllers)
    fig, axes = new_figure(n, 3, size=(15, max(4.5, 0.85 * n + 1.0)))
    grid = axes[0][0].get_gridspec()
    for ax in (*axes[:, 0], *axes[:, 2]):
        ax.remove()
    ax_x, ax_h = fig.add_subplot(grid[:, 0]), fig.add_subplot(grid[:, 2])
    colors = _colors(controllers)
    for row, name in enumerate(controllers):
        data = np.load(traj_dir / f"{regressor}_{name}.npz")
        c = colors[name]
        ax_x.plot(data["t"], data["states"][:, 0], lw=1.2, color=c)
        ax_x.plot(data["t"], data["states"][:, 1], lw=1.2, ls="--", color=c)
        ax_u = axes[row][1]
        ax_u.plot(data["t"], data["u"][:, 0], lw=0.8, color=c)
        ax_u.plot(data["t"], data["u"][:, 1], lw=0.8, ls="--", color=c)
        ax_u.set_ylim(-2.8, 2.8)
        ax_u.set_yticks([-2.5, 0.0, 2.5])
        ax_u.tick_params(labelsize=7)
        ax_u.text(1.01, 0.5, name, transform=ax_u.transAxes, ha="left", va="center", fontsize=8, color=c, fontweight="bold")
        if row < n - 1:
            ax_u.tick_params(labelbottom=False)
        ax_h.plot(data["t"], data["h_min"], lw=1.2, color=c)
    axes[0][1].set_title("(b) control inputs u_x (solid), u_y (dashed) [m/s]")
    axes[n - 1][1].set_xlabel("t [s]")
    ax_x.set_title("(a) states x (solid), y (dashed) [m]")
    ax_x.set_xlabel("t [s]")
    ax_h.axhline(0.0, color="k", lw=0.8)
    ax_h.axhspan(-1.0, 0.0, color="r", alpha=0.08, lw=0)
    ax_h.set_yscale("symlog", linthresh=1e-2)
    lowest = min(float(np.load(traj_dir / f"{regressor}_{c}.npz")["h_min"].min()) for c in controllers)
    ax_h.set_ylim(1.5 * lowest if lowest < 0 else 0.0, 2.0)
    ax_h.set_title("(c) minimum CBF value min_i h_i (symlog, linear below 0.01)")
    ax_h.set_xlabel("t [s]")
    _style_key(fig, colors, {"x / u_x": "-", "y / u_y": "--"}, "controller")
    fig.suptitle(f"Shoot the Gap, {regressor.replace('_', '-')} regressor")
    return save_figure(fig, path)


def plot_estimates(path: Path, regressors, controllers, traj_dir: Path) -> Path:
    """Fig 3.4: θ̂ against θ* per regressor, with each estimator's fixed-time bound T marked."""
    fig, axes = new_figure(1, len(regressors), size=(6.0 * len(regressors) + 1.8, 4.4))
    colors = _colors(controllers)
    window = 11.0
    peaks: dict[str, float] = {}
    for ax, regressor in zip(axes[0], regressors):
        theta_true, t_end = None, 0.0
        for name in controllers:
            data = np.load(traj_dir / f"{regressor}_{name}.npz")
            theta_true = data["theta_true"]
            t_end = max(t_end, float(data["t"][-1]))
            if len(data["theta"]) == 0:
                continue
            c = colors[name]
            n = min(len(data["t"]), len(data["theta"]))
            ax.plot(data["t"][:n], data["theta"][:n, 0], lw=1.2, color=c)
            ax.plot(data["t"][:n], data["theta"][:n, 1], lw=1.2, ls="--", color=c)
            if np.isfinite(data["bound"][0]):
                ax.axvline(data["bound"][0], color=c, lw=1.0, ls=":")
            peaks[name] = max(peaks.get(name, 0.0), float(np.max(np.abs(data["theta"][:n]))))
        for j, value in enumerate(theta_true):
            ax.axhline(value, color="k", lw=1.0, ls="-" if j == 0 else "--")
        ax.set_xscale("symlog", linthresh=0.01)  # the estimators settle in ms, the run lasts seconds
        ax.set_xlim(0.0, t_end)
        ax.set_ylim(-window, window)
        ax.set_xlabel("t [s] (symlog, linear below 0.01 s)")
        ax.set_ylabel("θ̂")
        ax.set_title(f"({'ab'[list(regressors).index(regressor)]}) {regressor.replace('_', '-')} regressor")
    labelled = {
        (name if peak <= window else f"{name} (off the window: |θ̂| up to {peak:.1e})"): colors[name] for name, peak in peaks.items()
    }
    _style_key(fig, labelled, {"θ̂₁ (θ*₁: black)": "-", "θ̂₂ (θ*₂: black)": "--", "bound T": ":"}, "estimator")
    fig.suptitle("Shoot the Gap: parameter estimates θ̂ and θ* (dotted: each estimator's fixed-time bound T)")
    return save_figure(fig, path)
