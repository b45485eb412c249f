"""``safe-envs reproduce reach-avoid`` — thesis §6.4.1.2, Figs 6.5–6.8.

The bicycle reach-avoid scenario under the C-CBF-QP (6.46) with the predictor–corrector law (6.35),
the input-constrained HO-CBF of Breeden & Panagou [168] and the exponential CBF of Nguyen &
Sreenath [40], each baseline at its four gain levels (most → least conservative). Every controller
is a config entry {label, filter, options, env}. Per controller: reached the goal disk by T, min h
per constraint, feasible steps and the first infeasible time.
"""

from __future__ import annotations

import functools

import numpy as np

from safe_envs.app.plotting import new_figure, save_figure
from safe_envs.app.studies.base import StudyContext, StudyResult, format_table, run_trials
from safe_envs.app.studies.consolidated_runs import feasibility, make_filtered, record_run, save_run

ENV_ID = "safe_envs/BicycleReachAvoid-v0"


def _file(label: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in label)


def run_one(key: dict, controllers: dict, env_overrides: dict, traj_dir: str) -> dict:
    spec = controllers[key["label"]]
    env = make_filtered(ENV_ID, {**env_overrides, **spec.get("env", {})}, spec["filter"], spec.get("options", {}))
    run = record_run(env, key["seed"])
    save_run(f"{traj_dir}/{_file(key['label'])}.npz", run)
    reached = np.flatnonzero(run["goal"])
    deadline = float(env.unwrapped.config["deadline"])
    return {
        "filter": spec["filter"],
        "reached_goal": bool(len(reached)) and float(run["t"][reached[0] + 1]) <= deadline + 1e-9,
        "reach_time": float(run["t"][reached[0] + 1]) if len(reached) else None,
        "final_distance": float(np.hypot(*(run["x"][-1, :2] - env.unwrapped.goal))),
        **{f"min_{n}": float(run["h"][:, i].min()) for i, n in enumerate(run["names"])},
        "safe": bool(run["h"].min() >= 0.0),
        "max_b": float(np.nanmax(run["b"])) if len(run["b"]) else None,
        **feasibility(run),
    }


def _figures(ctx: StudyContext, rows: list[dict], traj_dir) -> list:
    import gymnasium as gym
    from matplotlib.patches import Circle

    import safe_envs  # noqa: F401

    env = gym.make(ENV_ID, disable_env_checker=True, **ctx.config.get("env", {})).unwrapped
    env.reset(seed=0)
    data = {r["label"]: np.load(f"{traj_dir}/{_file(r['label'])}.npz") for r in rows}
    paths = []
    fig, ax = new_figure(1, 1, size=(6.5, 6.0))
    a = ax[0, 0]
    c = env.config
    for center in c["obstacle_centers"]:
        a.add_patch(Circle(center, c["obstacle_radius"], color="0.2"))
    reach = env.safety_spec.constraints[-1]
    probe = np.array([*env.goal, 0.0, 0.0, 0.0])
    for s in np.linspace(0.0, c["deadline"], 6):
        a.add_patch(Circle(env.goal, np.sqrt(max(float(reach.value(s, probe)), 0.0)), fill=False, ls="--", color="0.6", lw=0.7))
    a.add_patch(Circle(env.goal, c["goal_radius"], fill=False, ls=":", color="g", lw=1.5))
    style = {"c-cbf": "-", "ho-cbf": "--", "e-cbf": ":"}  # 15 paths: the line style tells the filter family
    for r in rows:
        d = data[r["label"]]
        a.plot(d["x"][:, 0], d["x"][:, 1], style.get(r["filter"], "-."), lw=1.2, label=r["label"])
    a.set(xlim=(-0.5, 3.5), ylim=(-0.75, 3.25), aspect="equal", xlabel="x [m]", ylabel="y [m]", title="Fig 6.5 XY paths")
    a.legend(fontsize=6)
    paths.append(save_figure(fig, ctx.out_dir / "fig6_5_paths.png"))
    fig, ax = new_figure(1, 2, size=(12.0, 4.0))
    for label, d in data.items():
        ax[0, 0].plot(d["t"][1:], d["u"][:, 0], lw=1, label=label)
        ax[0, 1].plot(d["t"][1:], d["u"][:, 1], lw=1, label=label)
    ax[0, 0].set(xlabel="t [s]", ylabel="ω [rad/s]", title="Fig 6.6 controls")
    ax[0, 1].set(xlabel="t [s]", ylabel="a [m/s²]")
    ax[0, 0].legend(fontsize=6)
    paths.append(save_figure(fig, ctx.out_dir / "fig6_6_controls.png"))
    for r in rows:
        if r["filter"] != "c-cbf":
            continue
        d = data[r["label"]]
        name = _file(r["label"])
        fig, ax = new_figure(1, 1, size=(7.0, 4.5))
        for i, n in enumerate(d["names"]):
            ax[0, 0].plot(d["t"], d["h"][:, i], lw=1, label=str(n))
        ax[0, 0].plot(d["t"][1:], d["H"], "k--", lw=1.2, label="H")
        ax[0, 0].plot(d["t"][1:], d["b"], "k:", lw=1.2, label="b_{2c+1}")
        ax[0, 0].axhline(0.0, color="r", lw=0.8)
        ax[0, 0].set(xlabel="t [s]", ylim=(-2.0, 10.0), title=f"Fig 6.7 h_i, H, b_{{2c+1}} — {r['label']}")
        ax[0, 0].legend(fontsize=6, ncol=2)
        paths.append(save_figure(fig, ctx.out_dir / f"fig6_7_{name}.png"))
        fig, ax = new_figure(1, 2, size=(12.0, 4.0))
        for i in range(d["w"].shape[1]):
            ax[0, 0].plot(d["t"][1:], d["w"][:, i], lw=1, label=f"w{i + 1}")
            ax[0, 1].plot(d["t"][1:], d["w_dot"][:, i], lw=1, label=f"ẇ{i + 1}")
        ax[0, 0].set(xlabel="t [s]", title=f"Fig 6.8 weights — {r['label']}")
        ax[0, 1].set(xlabel="t [s]", title="weight rates")
        ax[0, 0].legend(fontsize=6)
        paths.append(save_figure(fig, ctx.out_dir / f"fig6_8_{name}.png"))
    return paths


def run(ctx: StudyContext) -> StudyResult:
    cfg = ctx.config
    traj_dir = ctx.out_dir / "trajectories"
    traj_dir.mkdir(parents=True, exist_ok=True)
    controllers = {c["label"]: c for c in cfg["controllers"]}
    keys = [{"label": label, "seed": ctx.seed} for label in controllers]
    fn = functools.partial(run_one, controllers=controllers, env_overrides=cfg.get("env", {}), traj_dir=str(traj_dir))
    records = run_trials(keys, fn, ctx.trial_store("trials.jsonl"), workers=ctx.workers, desc="reach-avoid")
    rows = [{**r["key"], **{k: v for k, v in r.items() if k != "key"}} for r in records]
    names = [k[len("min_"):] for k in rows[0] if k.startswith("min_h")]
    table = format_table(
        rows,
        [("label", "Controller", "s"), ("reached_goal", "Reached by T", ""), ("final_distance", "final dist", ".3f")]
        + [(f"min_{n}", f"min {n}", ".3f") for n in names]
        + [("feasible_steps", "feasible steps", "d"), ("steps", "steps", "d"), ("first_infeasible_t", "first infeasible [s]", ".2f")],
        title="Thesis §6.4.1.2: bicycle reach-avoid",
    )
    return StudyResult(rows=rows, table=table, trials=len(rows), figures=_figures(ctx, rows, traj_dir))
