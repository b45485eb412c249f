"""``safe-envs reproduce warehouse`` — thesis §6.4.2.1, Figs 6.9–6.13, plus a Monte Carlo beyond the thesis.

The nominal scene (the thesis's starts, goals and traffic) is run once with the configured filter
(default ``c-cbf``: each robot's decentralized C-CBF-QP (6.46), others' inputs at their worst
case, weights by the QP law (6.25)) and the Appendix-A LQR nominal of every robot; its time series
give Figs 6.9 (XY paths), 6.10 (w per robot), 6.11 (controls), 6.12 (constituent h) and 6.13 (H).
The Monte Carlo runs N scenes with randomized robot starts and traffic timings
(``WarehouseEnv(randomize=True)``), trial k seeded from ``SeedSequence(seed).spawn(N)[k]``.

Per trial: success (every robot within the goal tolerance by t_f), each robot's reach time, the
minimum over the run of each constituent kind (speed (6.56), corridor (6.57), robot–robot and
robot–agent (6.58)) and of the physical clearance ‖p_i − p_j‖² − (2R)², whether any pair of a robot
and another agent came closer than 2R (collision), the fraction of steps whose control QP was
feasible, and of weight QPs that were optimal, the smallest weight and the smallest ‖∂H/∂x·g‖,
and the largest violation of any constituent on a step that started from a safe state with a
feasible QP (the C-CBF guarantee is for continuous time; the plant is Euler-stepped at Δt = 0.05).

Each scene runs under every configured variant (env and filter-option overrides), by default the
others' inputs at their worst case (the thesis's non-communicating robots), predicted zero (a
baseline), and the worst case with the slip CBF h_β = (π/3)² − β² added (``slip_limit``).
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import gymnasium as gym
import numpy as np

from safe_envs.errors import ConfigError
from safe_envs.app.plotting import new_figure, save_figure
from safe_envs.app.studies.base import StudyContext, StudyResult, format_table, proportion_ci95, run_trials

ENV_ID = "safe_envs/Warehouse-v0"
KINDS = ("speed", "corridor", "rff_robot", "rff_agent")


def trial_seeds(seed: int, n: int) -> list[int]:
    """One seed per Monte Carlo trial from ``SeedSequence(seed).spawn(n)``."""
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(int(seed)).spawn(n)]


@functools.lru_cache(maxsize=4)
def _setup(key: str):
    import safe_envs  # noqa: F401  (registers the ids in worker processes)
    from agents.registry import make_agent
    from wrappers.registry import make_filter

    filter_name, env_overrides, filter_options = json.loads(key)
    env = make_filter(gym.make(ENV_ID, disable_env_checker=True, **env_overrides), filter_name, record_timing=False, **filter_options)
    return env, make_agent(None, env)


def _kind(name: str) -> str:
    if name.startswith("speed"):
        return "speed"
    if name.startswith("corridor"):
        return "corridor"
    return "rff_robot" if name.count("robot") == 2 else "rff_agent"


def simulate(key: dict, filter_name: str, env_overrides: dict, filter_options: dict, record: bool = False) -> dict:
    """One trial (``key["scene"]``: "nominal" or "random"); with ``record`` also the figure series."""
    overrides = dict(env_overrides, randomize=key["scene"] == "random")
    env, policy = _setup(json.dumps([filter_name, overrides, filter_options], sort_keys=True))
    base = env.unwrapped
    _, info = env.reset(seed=key["seed"])
    policy.reset()
    names = base.safety_spec.names
    kinds = {n: _kind(n) for n in names}
    mins = {k: np.inf for k in KINDS}
    clearance = np.inf
    d2 = (2.0 * float(base.config["safe_radius"])) ** 2
    steps = feasible = weight_ok = weight_total = 0
    worst_after_feasible = 0.0  # largest violation on a step that started safe with a feasible QP
    start_safe = min(info["constraints"].values()) >= 0.0
    w_min, control_min = np.inf, np.inf
    series = {"t": [], "states": [base.state], "u": [], "w": [], "H": [], "h": []}
    done = False
    while not done:
        _, _, term, trunc, info = env.step(policy.act(base.state, base.t))
        done = term or trunc
        steps += 1
        ok = info["safety"]["status"] == "optimal"
        feasible += ok
        for n, v in info["constraints"].items():
            mins[kinds[n]] = min(mins[kinds[n]], v)
        lowest = min(info["constraints"].values())
        if ok and start_safe:
            worst_after_feasible = max(worst_after_feasible, -lowest)
        start_safe = lowest >= 0.0
        z = base.state.reshape(-1, 5)
        for i, j in base.pairs:
            clearance = min(clearance, float(np.sum((z[i, :2] - z[j, :2]) ** 2)) - d2)
        reports = [c.last_report for c in env.conditions]
        for c, rep in zip(env.conditions, reports):
            weight_total += 1
            weight_ok += rep["weight_qp_status"] == "optimal"
            w_min = min(w_min, float(np.min(c.w)))
            control_min = min(control_min, rep["controllability"])
        if record:
            series["t"].append(base.t)
            series["states"].append(base.state)
            series["u"].append(info["safety"]["u_safe"])
            series["w"].append([list(c.w) for c in env.conditions])
            series["H"].append([rep["H"] for rep in reports])
            series["h"].append([[info["constraints"][n] for n in base.robot_constraints[i]] for i in range(base.n_robots)])
    result = {
        "success": bool(info["success"]),
        "reach_times": list(info["reach_times"]),
        "collision": bool(info["collision"]),
        **{f"min_{k}": float(v) for k, v in mins.items()},
        "min_clearance": float(clearance),
        "violation_after_feasible": float(worst_after_feasible),
        "feasible_fraction": feasible / steps,
        "weight_qp_optimal_fraction": weight_ok / weight_total,
        "min_weight": float(w_min),
        "min_controllability": float(control_min),
        "end_time": float(base.t),
    }
    if record:
        result["series"] = {k: np.asarray(v, dtype=float) for k, v in series.items()}
        result["constituents"] = [list(c) for c in base.robot_constraints]
        result["walls"] = base.wall_polylines((-15.0, 11.0))
        result["goals"] = base.goals
        result["n_robots"] = base.n_robots
    return result


def run_one(key: dict, filter_name: str, env_overrides: dict, variant_options: dict) -> dict:
    """The per-trial record (module-level, so joblib can send it to worker processes)."""
    variant = variant_options[key["variant"]]
    return simulate(key, filter_name, {**env_overrides, **variant["env"]}, variant["filter_options"])


def summarize(label: str, records: list[dict]) -> dict:
    n = len(records)
    wins = sum(r["success"] for r in records)
    lo, hi = proportion_ci95(wins, n)
    finals = [max(r["reach_times"]) for r in records if r["success"]]
    row = {
        "scene": label,
        "trials": n,
        "success": wins / n,
        "success_ci95": [lo, hi],
        "avg_time": float(np.mean(finals)) if finals else None,
        "collisions": sum(r["collision"] for r in records),
        "feasible_fraction": float(np.mean([r["feasible_fraction"] for r in records])),
        "weight_qp_optimal_fraction": float(np.mean([r["weight_qp_optimal_fraction"] for r in records])),
        "min_weight": min(r["min_weight"] for r in records),
        "min_controllability": min(r["min_controllability"] for r in records),
        "min_clearance": min(r["min_clearance"] for r in records),
        "violation_after_feasible": max(r["violation_after_feasible"] for r in records),
    }
    for k in KINDS:
        row[f"min_{k}"] = min(r[f"min_{k}"] for r in records)
    return row


def run(ctx: StudyContext) -> StudyResult:
    cfg = ctx.config
    n = ctx.n_trials(cfg["trials"])
    variants = cfg["variants"]
    if not variants or len({v["label"] for v in variants}) != len(variants):
        raise ConfigError("warehouse: variants must be a non-empty list with distinct labels")
    scenes = [{"scene": "nominal", "trial": 0, "seed": int(ctx.seed)}]
    scenes += [{"scene": "random", "trial": k, "seed": s} for k, s in enumerate(trial_seeds(ctx.seed, n))]
    keys = [dict(scene, variant=v["label"]) for v in variants for scene in scenes]
    options = dict(filter_name=cfg["filter"], env_overrides=cfg.get("env", {}),
                   variant_options={v["label"]: {"env": v.get("env", {}), "filter_options": v.get("filter_options", {})} for v in variants})
    records = run_trials(keys, functools.partial(run_one, **options), ctx.trial_store("trials.jsonl"), workers=ctx.workers, desc="warehouse")
    rows = []
    for v in variants:
        sub = [r for r in records if r["key"]["variant"] == v["label"]]
        rows.append(dict(summarize("nominal (thesis)", sub[:1]), variant=v["label"]))
        if n:
            rows.append(dict(summarize("Monte Carlo", sub[1:]), variant=v["label"]))
    table = format_table(
        [dict(r, ci=f"[{r['success_ci95'][0]:.2f}, {r['success_ci95'][1]:.2f}]") for r in rows],
        [
            ("variant", "Others' inputs", "s"),
            ("scene", "Scene", "s"),
            ("trials", "N", "d"),
            ("success", "Success", ".3f"),
            ("ci", "95% CI", "s"),
            ("avg_time", "Avg. time [s]", ".2f"),
            ("collisions", "Collisions", "d"),
            ("feasible_fraction", "Feasible steps", ".4f"),
            ("min_speed", "min h_v", ".3g"),
            ("min_corridor", "min h_c", ".3g"),
            ("min_rff_robot", "min h_r (robots)", ".3g"),
            ("min_rff_agent", "min h_r (agents)", ".3g"),
            ("min_clearance", "min D²−(2R)²", ".3g"),
            ("violation_after_feasible", "max viol. (feasible, safe start)", ".3g"),
            ("min_weight", "min w", ".3g"),
        ],
        title=f"Warehouse (§6.4.2.1), filter {cfg['filter']}",
    )
    first = options["variant_options"][variants[0]["label"]]
    figures = make_figures(ctx.out_dir, keys[0], dict(filter_name=cfg["filter"], env_overrides={**cfg.get("env", {}), **first["env"]},
                                                      filter_options=first["filter_options"]))
    return StudyResult(rows=rows, table=table, trials=len(records), figures=figures)


# ---------------------------------------------------------------------------------------- figures
STYLES = ("-", ":", "-.")


def make_figures(out_dir: Path, key: dict, options: dict) -> list[Path]:
    """Figs 6.9–6.13 from the nominal scene, shaped like the thesis's."""
    rec = simulate(key, record=True, **options)
    s, nr = rec["series"], rec["n_robots"]
    t = s["t"]
    states = s["states"]
    paths = []

    fig, axes = new_figure(1, 1, size=(6, 6))
    ax = axes[0][0]
    for wall in rec["walls"]:
        ax.plot(wall[:, 0], wall[:, 1], color="k", lw=1.5)
    ax.axhspan(-1.5, 1.5, color="0.9", zorder=0)
    for i in range(states.shape[1] // 5):
        color = "tab:blue" if i < nr else "tab:red"
        ax.plot(states[:, 5 * i], states[:, 5 * i + 1], color=color, lw=1.2)
        ax.plot(states[0, 5 * i], states[0, 5 * i + 1], "o", color=color, ms=4)
    for g in rec["goals"]:
        ax.plot(g[0], g[1], "*", color="tab:green", ms=10)
    ax.set_xlim(-15, 15)
    ax.set_ylim(-15, 11)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Fig 6.9: XY paths (robots blue, non-responsive agents red)", fontsize=9)
    paths.append(save_figure(fig, out_dir / "fig6_9_paths.png"))

    labels = [[_short(n, i) for n in rec["constituents"][i]] for i in range(nr)]
    fig, axes = new_figure(1, 1, size=(8, 4.5))
    ax = axes[0][0]
    for i in range(nr):
        for k in range(s["w"].shape[2]):
            ax.plot(t, s["w"][:, i, k], ls=STYLES[i % 3], color=f"C{k}", lw=1.0, label=labels[i][k] if i == 0 else None)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("w")
    ax.set_title("Fig 6.10: weights w (robot 1 solid, 2 dotted, 3 dash-dot)", fontsize=9)
    ax.legend(fontsize=6, ncol=5)
    paths.append(save_figure(fig, out_dir / "fig6_10_weights.png"))

    fig, axes = new_figure(1, 2, size=(10, 4))
    for i in range(nr):
        axes[0][0].plot(t, s["u"][:, 2 * i + 1], ls=STYLES[i % 3], label=f"robot {i + 1}")
        axes[0][1].plot(t, s["u"][:, 2 * i], ls=STYLES[i % 3], label=f"robot {i + 1}")
    for ax, title in zip(axes[0], ("(a) acceleration a [m/s²]", "(b) slip-angle rate ω [rad/s]")):
        ax.set_xlabel("t [s]")
        ax.set_title(f"Fig 6.11 {title}", fontsize=9)
        ax.legend(fontsize=7)
    paths.append(save_figure(fig, out_dir / "fig6_11_controls.png"))

    fig, axes = new_figure(1, nr, size=(5 * nr, 4))
    for i in range(nr):
        ax = axes[0][i]
        for k in range(s["h"].shape[2]):
            ax.plot(t, s["h"][:, i, k], color=f"C{k}", lw=1.0, label=labels[i][k])
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_yscale("symlog", linthresh=0.1)
        ax.set_xlabel("t [s]")
        ax.set_title(f"Fig 6.12: constituent h, robot {i + 1}", fontsize=9)
        ax.legend(fontsize=6, ncol=2)
    paths.append(save_figure(fig, out_dir / "fig6_12_constituents.png"))

    fig, axes = new_figure(1, 1, size=(7, 4))
    ax = axes[0][0]
    for i in range(nr):
        ax.plot(t, s["H"][:, i], ls=STYLES[i % 3], label=f"robot {i + 1}")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("H")
    ax.set_title("Fig 6.13: C-CBF H (6.18) per robot", fontsize=9)
    ax.legend(fontsize=7)
    paths.append(save_figure(fig, out_dir / "fig6_13_ccbf.png"))
    return paths


def _short(name: str, ego: int) -> str:
    """A constituent's legend label from robot ``ego``'s point of view (others as AgentA/B, agents 1–6)."""
    if name.startswith("speed"):
        return "h_v"
    if name.startswith("corridor"):
        return "h_c"
    parts = name.split("_")[1:]  # rff_<kind>_<i>_<kind>_<j>
    other = [f"{parts[k]}_{parts[k + 1]}" for k in (0, 2) if f"{parts[k]}_{parts[k + 1]}" != f"robot_{ego}"][0]
    kind, idx = other.split("_")
    return f"h_r robot {int(idx) + 1}" if kind == "robot" else f"h_r agent {int(idx) + 1}"
