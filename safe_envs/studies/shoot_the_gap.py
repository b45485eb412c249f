"""``safe-envs reproduce shoot-the-gap`` — thesis §3.4.1, Figs 3.1–3.3.

Every controller is a filter name run on ``ShootTheGap-v0`` with the zero nominal input, i.e. the
minimum-norm CLF-CBF-QP (3.60) with that filter's treatment of the unknown θ, once per regressor.
Per run: reached the goal (and when), min h over the run, safe (min h ≥ 0), QP feasibility.
"""

from __future__ import annotations

import functools
from pathlib import Path

import gymnasium as gym
import numpy as np

from safe_envs.plotting import downsample, new_figure, save_figure
from safe_envs.studies.base import StudyContext, StudyResult, TrialStore, format_table, run_trials

ENV_ID = "safe_envs/ShootTheGap-v0"


def run_one(key: dict, env_overrides: dict, filter_options: dict, traj_dir: str) -> dict:
    """One closed-loop run; saves its (thinned) trajectory for the figures."""
    import safe_envs  # noqa: F401  (registers ids in worker processes)
    from agents.registry import make_agent
    from safe_envs.rollout import run_episode
    from wrappers.registry import make_filter

    env = gym.make(ENV_ID, disable_env_checker=True, regressor=key["regressor"], **env_overrides)
    env = make_filter(env, key["controller"], **filter_options.get(key["controller"], {}))
    ep = run_episode(env, make_agent("zero", env), seed=key.get("seed", 0), keep_infos=True)
    reached = [i for i, info in enumerate(ep.infos) if info["goal_reached"]]
    h_min = np.minimum.reduce([v for v in ep.constraints.values()])
    idx = downsample(len(ep.t))
    np.savez_compressed(
        Path(traj_dir) / f"{key['regressor']}_{key['controller']}.npz",
        t=ep.t[idx],
        states=ep.states[idx],
        u=ep.u_applied[np.minimum(idx, len(ep.u_applied) - 1)],
        h_min=h_min[idx],
    )
    return {
        "reached_goal": bool(reached),
        "reach_time": float(ep.t[reached[0] + 1]) if reached else None,
        "min_h": float(h_min.min()),
        "safe": bool(h_min.min() >= 0.0),
        "feasible": all(s == "optimal" for s in ep.status),
        "infeasible_steps": int(sum(s != "optimal" for s in ep.status)),
        "final_distance": float(np.linalg.norm(ep.states[-1])),
    }


def run(ctx: StudyContext) -> StudyResult:
    cfg = ctx.config
    traj_dir = ctx.out_dir / "trajectories"
    traj_dir.mkdir(parents=True, exist_ok=True)
    keys = [{"regressor": r, "controller": c, "seed": ctx.seed} for r in cfg["regressors"] for c in cfg["controllers"]]
    fn = functools.partial(run_one, env_overrides=cfg.get("env", {}), filter_options=cfg.get("filters", {}), traj_dir=str(traj_dir))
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
        ],
        title="Shoot the Gap (thesis §3.4.1): CLF-CBF-QP (3.60) per controller",
    )
    figures = [plot_setup(ctx.out_dir / "fig3_1_setup.png", records, traj_dir)]
    for regressor, number in (("full_rank", "3_2"), ("rank_deficient", "3_3")):
        if regressor in cfg["regressors"]:
            figures.append(plot_runs(ctx.out_dir / f"fig{number}_{regressor}.png", regressor, cfg["controllers"], traj_dir))
    return StudyResult(rows=rows, table=table, trials=len(records), figures=figures)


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
    axes[0][0].legend(fontsize=7)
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
        ax.legend(fontsize=7)
    fig.suptitle(f"Shoot the Gap, {regressor.replace('_', '-')} regressor")
    return save_figure(fig, path)
