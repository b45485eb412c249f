"""``safe-envs reproduce koopman`` — thesis §4.4.2, Figs 4.1–4.4.

Every controller is a filter name on ``DoubleIntegratorLemniscate-v0`` with the lemniscate tracker
as nominal input u⁰ of the CBF-QP (4.53): ``none`` (the nominal tracker, no estimation),
``dd-km`` and ``dd-kg`` (the naive data-driven baselines), ``koopman-naive`` (the FxT estimate
taken as exact), ``koopman-robust`` (4.48) and ``koopman-robust-adaptive`` (4.51), each with or
without the measurement noise the config lists, and each in a *variant*: ``thesis`` (the filter's
defaults: the thesis's sinusoid basis, the printed bound) or a named set of option overrides from
the config's ``variants`` (e.g. the author's monomial basis, the corollary-3.2 form of ξ(t)). All
runs share one scenario seed (one wind draw), from ``SeedSequence(seed).spawn``.

Per run: min h₁, min h₂ (the physical disc constraints), safe (both ≥ 0 throughout), the number
of infeasible QP steps, the estimation error ‖d − d̂‖∞ at the filter's state before each step
(the study reads the plant's true d; filters never do), its settling time (the first time after
which it stays below ``settle_tolerance``) next to T of (4.38) and the time ξ(t) reaches 0.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import gymnasium as gym
import numpy as np

from safe_envs.app.plotting import downsample, new_figure, save_figure
from safe_envs.app.studies.base import StudyContext, StudyResult, format_table, run_trials
from safe_envs.config import merge_config
from safe_envs.errors import ConfigError, UnknownNameError

ENV_ID = "safe_envs/DoubleIntegratorLemniscate-v0"
THESIS_T = 0.12  # the fixed time printed in §4.4.2
THESIS_VARIANT = "thesis"  # the filters' defaults: sinusoid basis (§4.4.2), ξ(t) as printed


def run_name(key: dict) -> str:
    """The run's file stem: controller, variant and noise, e.g. ``koopman-robust_monomial_noise``."""
    return f"{key['controller']}_{key['variant']}_{'noise' if key['noise'] else 'clean'}"


def filter_options_of(key: dict, filter_options: dict, variants: dict) -> dict:
    """The run's filter options: the controller's ``filters`` entry, then its variant's overrides."""
    options = filter_options.get(key["controller"], {})
    variant = key["variant"]
    if variant == THESIS_VARIANT:
        return options
    if variant not in variants:
        raise UnknownNameError(f"koopman study: unknown variant {variant!r}; the config defines {sorted(variants)} and {THESIS_VARIANT!r}")
    return merge_config(options, variants[variant], strict=False)


def _make(key: dict, env_overrides: dict, noise: dict, filter_options: dict):
    import safe_envs  # noqa: F401 (registers the ids in a worker process)
    from wrappers import make_filter

    env_kw = dict(env_overrides)
    if key["noise"]:
        env_kw["measurement_noise"] = dict(noise)
    env = gym.make(ENV_ID, disable_env_checker=True, **env_kw)
    return make_filter(env, key["controller"], **filter_options)


def simulate(env, seed: int) -> dict:
    """One closed loop with the lemniscate tracker; arrays per step (index 0 = the initial state).

    Per step before it is taken: the true d at the filter's state (the env's ``info["disturbance"]``
    of the state it reached), the d̂ the filter's rows used (``info["safety"]["koopman"]``) and, for
    the FxT estimator, ξ(t) (4.43) at that state — also for the naive filter, which ignores it.
    """
    from agents import make_agent

    base = env.unwrapped
    policy = make_agent("lemniscate-tracker", env)
    est = env.estimators[0] if env.estimators else None
    has_bound = getattr(est, "has_error_bound", False)
    _, info = env.reset(seed=seed)
    h = [list(info["constraints"].values())]
    ts, xs, us, status, d_true, d_hat, xi = [base.t], [base.state], [], [], [], [], []
    done = False
    while not done:
        x, t = base.state, base.t
        d_here = info["disturbance"]
        if has_bound:
            xi.append(est.disturbance_error_bound(t, x))
        _, _, terminated, truncated, info = env.step(policy.act(x, t))
        done = terminated or truncated
        if est is not None:
            d_true.append(d_here)
            d_hat.append(info["safety"]["koopman"]["disturbance_estimate"][2:4])
        ts.append(base.t)
        xs.append(base.state)
        us.append(info["safety"]["u_safe"])
        status.append(info["safety"]["status"])
        h.append(list(info["constraints"].values()))
    return {
        "t": np.asarray(ts), "states": np.asarray(xs), "u": np.asarray(us), "h": np.asarray(h), "status": status,
        "d": np.asarray(d_true) if d_true else np.zeros((0, 2)), "d_hat": np.asarray(d_hat) if d_hat else np.zeros((0, 2)),
        "xi": np.asarray(xi), "estimator": est,
    }


def settling_time(t: np.ndarray, error: np.ndarray, tolerance: float) -> float | None:
    """The first time after which ``error`` stays ≤ ``tolerance`` to the end (None if it never does)."""
    above = np.flatnonzero(error > tolerance)
    if len(above) == 0:
        return float(t[0])
    last = above[-1]
    return None if last + 1 >= len(t) else float(t[last + 1])


def run_one(
    key: dict, env_overrides: dict, noise: dict, filter_options: dict, variants: dict, traj_dir: str, settle_tolerance: float
) -> dict:
    """One run; saves its thinned trajectory for the figures and returns the table row."""
    env = _make(key, env_overrides, noise, filter_options_of(key, filter_options, variants))
    run = simulate(env, key["env_seed"])
    est = run["estimator"]
    h = run["h"]
    rec = {
        "min_h1": float(h[:, 0].min()),
        "min_h2": float(h[:, 1].min()),
        "safe": bool(h.min() >= 0.0),
        "infeasible_steps": int(sum(s != "optimal" for s in run["status"])),
        "steps": len(run["status"]),
        "mean_tracking_error": None,
        "fixed_time_T": getattr(est, "settling_time", None),
        "xi_zero_time": est.error_bound_model.zero_time if getattr(est, "has_error_bound", False) else None,
        "settle_time": None,
        "max_error_after_T": None,
    }
    rec["feasible"] = rec["infeasible_steps"] == 0
    base = env.unwrapped
    ref = np.array([base.reference(t)[0] for t in run["t"]])
    rec["mean_tracking_error"] = float(np.mean(np.hypot(*(run["states"][:, :2] - ref).T)))
    t_steps = run["t"][:-1]
    if est is not None:
        err = np.abs(run["d"] - run["d_hat"]).max(axis=1)
        rec["settle_time"] = settling_time(t_steps, err, settle_tolerance)
        T = rec["fixed_time_T"] if rec["fixed_time_T"] is not None else 0.0
        later = err[t_steps > T]
        rec["max_error_after_T"] = float(later.max()) if len(later) else None
        rec["median_error"] = float(np.median(err))
        if len(run["xi"]):  # the FxT estimator: does ξ(t) (4.43) bound the error along this run?
            exceeded = np.flatnonzero(err > run["xi"])
            rec["bound_exceeded_steps"] = int(len(exceeded))
            rec["bound_first_exceeded_t"] = float(t_steps[exceeded[0]]) if len(exceeded) else None
    idx = downsample(len(run["t"]))
    fine = np.arange(min(len(t_steps), 400))  # the first 0.4 s at full rate (Fig 4.3's transient)
    np.savez_compressed(
        Path(traj_dir) / f"{run_name(key)}.npz",
        t=run["t"][idx], states=run["states"][idx], h=h[idx], u=run["u"][np.minimum(idx, len(run["u"]) - 1)],
        t_d=t_steps[np.minimum(idx, len(t_steps) - 1)] if len(run["d"]) else np.zeros(0),
        d=run["d"][np.minimum(idx, len(run["d"]) - 1)] if len(run["d"]) else np.zeros((0, 2)),
        d_hat=run["d_hat"][np.minimum(idx, len(run["d"]) - 1)] if len(run["d"]) else np.zeros((0, 2)),
        t_fine=t_steps[fine] if len(run["d"]) else np.zeros(0),
        d_fine=run["d"][fine] if len(run["d"]) else np.zeros((0, 2)),
        d_hat_fine=run["d_hat"][fine] if len(run["d"]) else np.zeros((0, 2)),
        T=np.array([np.nan if rec["fixed_time_T"] is None else rec["fixed_time_T"]]),
    )
    return rec


def run(ctx: StudyContext) -> StudyResult:
    cfg = ctx.config
    traj_dir = ctx.out_dir / "trajectories"
    traj_dir.mkdir(parents=True, exist_ok=True)
    env_seed = int(np.random.SeedSequence(ctx.seed).spawn(1)[0].generate_state(1)[0])
    variants = cfg.get("variants", {})
    keys = [
        {"controller": r["controller"], "variant": r.get("variant", THESIS_VARIANT), "noise": bool(r["noise"]), "env_seed": env_seed}
        for r in cfg["runs"]
    ]
    for key in keys:  # a bad variant fails here, before any run
        if "_" in key["variant"]:
            raise ConfigError(f"koopman study: variant names may not contain '_' (it separates the file names' parts), got {key['variant']!r}")
        filter_options_of(key, cfg.get("filters", {}), variants)
    fn = functools.partial(
        run_one, env_overrides=cfg.get("env", {}), noise=cfg["noise"], filter_options=cfg.get("filters", {}),
        variants=variants, traj_dir=str(traj_dir), settle_tolerance=float(cfg["settle_tolerance"]),
    )
    records = run_trials(keys, fn, ctx.trial_store("trials.jsonl"), workers=ctx.workers, desc="koopman")
    rows = [
        {"controller": r["key"]["controller"], "variant": r["key"]["variant"], "noise": r["key"]["noise"], **{k: v for k, v in r.items() if k != "key"}}
        for r in records
    ]
    table = format_table(
        rows,
        [
            ("controller", "Controller", "s"),
            ("variant", "Variant", "s"),
            ("noise", "Noise", ""),
            ("min_h1", "min h1", ".3f"),
            ("min_h2", "min h2", ".3f"),
            ("safe", "Safe", ""),
            ("infeasible_steps", "infeasible", "d"),
            ("settle_time", f"settled(<{cfg['settle_tolerance']}) [s]", ".3f"),
            ("fixed_time_T", "T (4.38) [s]", ".4f"),
            ("xi_zero_time", "ξ=0 at [s]", ".2f"),
            ("max_error_after_T", "max|d̃|∞ after T", ".3f"),
            ("bound_exceeded_steps", "|d̃|∞>ξ steps", "d"),
            ("bound_first_exceeded_t", "first |d̃|∞>ξ [s]", ".3f"),
            ("mean_tracking_error", "track err [m]", ".3f"),
        ],
        title=f"Koopman FxT identification (thesis §4.4.2): CBF-QP (4.53); thesis T = {THESIS_T} s",
    )
    # Figs 4.1–4.4 show the thesis-variant runs; the variants get one comparison figure of their own
    names = [run_name(r["key"]) for r in records if r["key"]["variant"] == THESIS_VARIANT]
    variant_names = [run_name(r["key"]) for r in records if r["key"]["variant"] != THESIS_VARIANT]
    figures = [
        plot_paths(ctx.out_dir / "fig4_1_paths.png", names, traj_dir, cfg.get("env", {})),
        plot_barriers(ctx.out_dir / "fig4_2_barriers.png", names, traj_dir),
        plot_disturbance(ctx.out_dir / "fig4_3_disturbance.png", [n for n in names if not n.startswith("none")], traj_dir),
        plot_inputs(ctx.out_dir / "fig4_4_inputs.png", names, traj_dir),
    ]
    if variant_names:
        figures.append(plot_variants(ctx.out_dir / "fig_variants.png", variant_names, names, traj_dir))
    return StudyResult(rows=rows, table=table, trials=len(records), figures=figures, extra={"thesis_T": THESIS_T})


def _colors(names):
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return {n: cmap(i % 10) for i, n in enumerate(names)}


def _label(name: str) -> str:
    controller, variant, noise = name.rsplit("_", 2)
    return controller + ("" if variant == THESIS_VARIANT else f" [{variant}]") + (" (noise)" if noise == "noise" else "")


def plot_paths(path: Path, names, traj_dir: Path, env_overrides: dict) -> Path:
    """Fig 4.1: XY paths among the obstacles, with the reference lemniscate."""
    from matplotlib.patches import Circle

    import safe_envs  # noqa: F401

    probe = gym.make(ENV_ID, disable_env_checker=True, **env_overrides).unwrapped
    fig, axes = new_figure(1, 1, size=(8.5, 5.5))
    ax = axes[0][0]
    for c in probe.config["obstacle_centers"]:
        ax.add_patch(Circle(c, probe.config["obstacle_radius"], color="0.75"))
    ts = np.linspace(0.0, 10.0, 600)
    ref = np.array([probe.reference(t)[0] for t in ts])
    ax.plot(ref[:, 0], ref[:, 1], "k:", lw=1.0, label="reference")
    colors = _colors(names)
    for n in names:
        s = np.load(traj_dir / f"{n}.npz")["states"]
        ax.plot(s[:, 0], s[:, 1], lw=1.2, color=colors[n], ls="--" if n.endswith("noise") else "-", label=_label(n))
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Fig 4.1: XY paths (grey: obstacles)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return save_figure(fig, path)


def plot_barriers(path: Path, names, traj_dir: Path) -> Path:
    """Fig 4.2: h₁ and h₂ over time (symlog, so that violations and the approach to 0 show)."""
    fig, axes = new_figure(1, 2, size=(12, 4.2))
    colors = _colors(names)
    for j, ax in enumerate(axes[0]):
        for n in names:
            data = np.load(traj_dir / f"{n}.npz")
            ax.plot(data["t"], data["h"][:, j], lw=1.0, color=colors[n], ls="--" if n.endswith("noise") else "-", label=_label(n))
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_yscale("symlog", linthresh=0.1)
        ax.set_xlabel("t [s]")
        ax.set_title(f"Fig 4.2: h{j + 1}(z) (safe ≥ 0)")
    # a fixed place: loc="best" searches 10 000-point lines and warns (an error under pytest) when slow
    axes[0][1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return save_figure(fig, path)


def plot_disturbance(path: Path, names, traj_dir: Path) -> Path:
    """Fig 4.3, x and y: the estimation error d̂ − d over the run (symlog) and d̂ with the true d over
    the first 0.4 s, with T (4.38) marked. Each run's d is the wind along its own path (the paths
    part after ≈ 1.6 s), so each run is compared with its own d."""
    fig, axes = new_figure(2, 2, size=(12, 6.5))
    colors = _colors(names)
    runs = {n: np.load(traj_dir / f"{n}.npz") for n in names}
    runs = {n: data for n, data in runs.items() if len(data["d"])}
    T = next((float(data["T"][0]) for data in runs.values() if np.isfinite(data["T"][0])), math.nan)
    for col, comp in enumerate("xy"):
        for k, (n, data) in enumerate(runs.items()):
            ls = "--" if n.endswith("noise") else "-"
            axes[0][col].plot(data["t_d"], data["d_hat"][:, col] - data["d"][:, col], lw=0.8, color=colors[n], ls=ls, label=_label(n))
            axes[1][col].plot(data["t_fine"], data["d_fine"][:, col], "k-", lw=1.6, alpha=0.3, label="true d (each run's)" if k == 0 else None)
            axes[1][col].plot(data["t_fine"], data["d_hat_fine"][:, col], lw=0.8, color=colors[n], ls=ls)
        for row in (0, 1):
            if np.isfinite(T):
                axes[row][col].axvline(T, color="r", lw=0.8, ls=":", label="T (4.38)")
            axes[row][col].set_xlabel("t [s]")
        axes[0][col].set_yscale("symlog", linthresh=0.1)
        axes[0][col].set_ylabel(f"d̂_{comp} − d_{comp} [m/s²]")
        axes[0][col].set_title(f"Fig 4.3: error of the d_{comp} estimates")
        axes[1][col].set_ylabel(f"d_{comp}, d̂_{comp} [m/s²]")
        axes[1][col].set_title("first 0.4 s: d (grey) and its estimates")
        axes[1][col].set_ylim(-12, 12)
    axes[0][1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[1][1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return save_figure(fig, path)


def plot_inputs(path: Path, names, traj_dir: Path) -> Path:
    """Fig 4.4: the applied inputs a_x, a_y, one panel row per run."""
    fig, axes = new_figure(len(names), 1, size=(10, 1.3 * len(names) + 1.0))
    colors = _colors(names)
    for row, n in enumerate(names):
        data = np.load(traj_dir / f"{n}.npz")
        ax = axes[row][0]
        ax.plot(data["t"], data["u"][:, 0], lw=0.7, color=colors[n], label="a_x")
        ax.plot(data["t"], data["u"][:, 1], lw=0.7, color=colors[n], ls="--", label="a_y")
        ax.set_ylabel(_label(n), fontsize=7)
        ax.set_ylim(-105, 105)
    axes[-1][0].set_xlabel("t [s]")
    axes[0][0].set_title("Fig 4.4: control inputs (solid a_x, dashed a_y)")
    return save_figure(fig, path)


def plot_variants(path: Path, variant_names, thesis_names, traj_dir: Path) -> Path:
    """The variants beside their thesis-variant twins: min(h₁, h₂) and ‖d − d̂‖∞ over time."""
    twins = {f"{controller}_{THESIS_VARIANT}_{noise}" for controller, _, noise in (n.rsplit("_", 2) for n in variant_names)}
    shown = [n for n in thesis_names if n in twins] + list(variant_names)
    fig, axes = new_figure(1, 2, size=(13, 4.5))
    colors = _colors(shown)
    for n in shown:
        data = np.load(traj_dir / f"{n}.npz")
        ls = "-" if n in variant_names else ":"
        axes[0][0].plot(data["t"], data["h"].min(axis=1), lw=1.0, color=colors[n], ls=ls, label=_label(n))
        if len(data["d"]):
            err = np.abs(data["d"] - data["d_hat"]).max(axis=1)
            axes[0][1].plot(data["t_d"], np.maximum(err, 1e-6), lw=0.8, color=colors[n], ls=ls, label=_label(n))
    axes[0][0].axhline(0.0, color="k", lw=0.8)
    axes[0][0].set_yscale("symlog", linthresh=0.1)
    axes[0][0].set_title("min(h1, h2) (safe ≥ 0); dotted: the thesis variant")
    axes[0][1].set_yscale("log")
    axes[0][1].set_title("‖d − d̂‖∞ [m/s²] at the filter's state")
    for ax in axes[0]:
        ax.set_xlabel("t [s]")
    axes[0][1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return save_figure(fig, path)
