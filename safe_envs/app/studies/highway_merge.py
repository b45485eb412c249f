"""``safe-envs reproduce highway-merge`` — thesis §5.3.2: Tables 5.3–5.5, Figs 5.3–5.5.

For every configuration of ``configs/highway-merge.yaml`` (ρ ≤ 0.01: Table 5.5; ρ ≤ 0.12: the
collision barriers' first-level ρ_d raised, docs/highway_merge.md §Configurations) the study runs N
trials (default 1000) of ``HighwayMerge-v0`` behind the ``ra-cbf`` filter (11 cascaded RA-CBF rows)
with the merge LQR nominal. Trial i's seed is drawn from ``SeedSequence(seed).spawn(N)[i]``, the
same for every configuration. η_i (Table 5.3) come from the env config written by
``python -m safe_envs.app.studies.highway_eta`` (``configs/highway-merge-eta.yaml``).

Per trial: collided (some h0 = ‖p_e − p_j‖² − d² < 0 at a step), left the road (the ego's centre
off the road at a step), unsafe w.r.t. the RA-CBF safe sets (some h_i < 0, i.e. B_i ≥ 1: what ρ
bounds), merged (|y| < 0.25 m at T), which vehicles the ego ended behind / ahead of, infeasible QP
steps; thinned trajectories and inputs for the figures.

Traffic: ``traffic: batched`` (default) runs :class:`~safe_envs.traffic.batched_idm.BatchedIDMTraffic`,
tested equal to highway-env's IDM step for step; ``traffic: highway-env`` runs highway-env itself.
Fig. 5.3's snapshots always come from highway-env's renderer, re-running the highlighted trial on
highway-env.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any

import numpy as np

from safe_envs.app.plotting import new_figure, save_figure
from safe_envs.app.studies.base import StudyContext, StudyResult, TrialStore, config_fingerprint, format_table, proportion_ci95, run_trials
from safe_envs.config import configs_dir, load_yaml, merge_config

TRAFFIC_BACKENDS = ("batched", "highway-env")
_ENVS: dict[str, Any] = {}  # per worker process: one filtered env per (configuration, traffic)


def env_config(cfg: dict, configuration: dict) -> dict:
    """The env config of one configuration: the η file, then the study's ``env``, then the configuration's ``env``."""
    base = load_yaml(configs_dir() / cfg["eta_config"]).get("env", {}) if cfg.get("eta_config") else {}
    return merge_config(merge_config(base, cfg.get("env", {}), strict=False), configuration.get("env", {}), strict=False)


def make_env(config: dict, traffic: str, filter_name: str | None):
    """A HighwayMerge env (traffic backend ``traffic``) under ``filter_name`` (None: unfiltered) and its nominal."""
    import safe_envs  # noqa: F401  (registers the ids in worker processes)
    from agents.registry import make_agent
    from safe_envs.errors import ConfigError
    from safe_envs.scenarios.highway_merge import HighwayMergeEnv
    from wrappers import make_filter

    if traffic not in TRAFFIC_BACKENDS:
        raise ConfigError(f"traffic must be one of {TRAFFIC_BACKENDS}, got {traffic!r}")
    base = HighwayMergeEnv(config=config)
    if traffic == "batched":
        from safe_envs.traffic.batched_idm import BatchedIDMTraffic

        base.traffic = BatchedIDMTraffic(base.road)
    env = base if filter_name is None else make_filter(base, filter_name, record_timing=False)
    return env, make_agent(None, base)


def trial_seeds(seed: int, n: int) -> list[int]:
    """One integer seed per trial from ``SeedSequence(seed).spawn(n)``."""
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(n)]


def run_episode(env, policy, seed: int, every: int) -> dict:
    """One episode; per-step outcomes and the trajectory / applied inputs thinned to every ``every`` steps."""
    base = env.unwrapped
    _, info = env.reset(seed=seed)
    states, inputs, statuses = [base.state], [], []
    collided = off_road = unsafe = False
    unsafe_road = unsafe_collision = False
    while True:
        u = policy.act(base.state, base.t)
        _, _, term, trunc, info = env.step(u)
        safety = info.get("safety")
        inputs.append(np.asarray(safety["u_safe"] if safety else u, dtype=float))
        statuses.append(safety["status"] if safety else "optimal")
        states.append(base.state)
        collided |= info["collided"]
        off_road |= info["off_road"]
        h = info["constraints"]
        unsafe_road |= h["road"] < 0.0
        unsafe_collision |= any(v < 0.0 for k, v in h.items() if k != "road")
        if term or trunc:
            break
    unsafe = unsafe_road or unsafe_collision
    states, inputs = np.asarray(states), np.asarray(inputs)
    return {
        "collided": bool(collided),
        "off_road": bool(off_road),
        "unsafe": bool(unsafe),
        "unsafe_road": bool(unsafe_road),
        "unsafe_collision": bool(unsafe_collision),
        "merged": bool(info["merged"]),
        "ahead_of": info["ahead_of"],
        "behind": info["behind"],
        "infeasible_steps": int(sum(s != "optimal" for s in statuses)),
        "xy": states[::every, :2].round(3).tolist(),
        "u": inputs[::every].round(5).tolist(),
    }


def run_trial(key: dict, cfg: dict) -> dict:
    """Trial ``key["trial"]`` of configuration ``key["config"]`` (module level: joblib pickles it)."""
    configuration = next(c for c in cfg["configurations"] if c["name"] == key["config"])
    cache = (key["config"], cfg["traffic"])
    if cache not in _ENVS:
        _ENVS[cache] = make_env(env_config(cfg, configuration), cfg["traffic"], "ra-cbf")
    env, policy = _ENVS[cache]
    return run_episode(env, policy, key["seed"], int(cfg["record_every"]))


def design_risk(env_cfg: dict, n_vehicles: int) -> float:
    """ρ_d of a configuration: 1 − (1 − Π_i ρ_{d,i}^road)(1 − Π_i ρ_{d,i}^collision)^N (Theorem 5.4 and independence, §5.3.2)."""
    road = float(np.prod(env_cfg["risk"]["road"]["rho_d"]))
    coll = float(np.prod(env_cfg["risk"]["collision"]["rho_d"]))
    return 1.0 - (1.0 - road) * (1.0 - coll) ** n_vehicles


def summarize(name: str, records: list[dict], rho_spec: float, conflict: int) -> dict:
    n = len(records)
    count = lambda key: sum(bool(r[key]) for r in records)  # noqa: E731
    safe_merges = sum(r["merged"] and not r["collided"] and not r["off_road"] for r in records)
    unsafe = count("unsafe")
    return {
        "configuration": name,
        "trials": n,
        "specified_rho": rho_spec,
        "measured_rho": unsafe / n,
        "measured_rho_ci95": list(proportion_ci95(unsafe, n)),
        "unsafe_road": count("unsafe_road") / n,
        "unsafe_collision": count("unsafe_collision") / n,
        "safe_merges": safe_merges / n,
        "merged": count("merged") / n,
        "on_highway_at_T": sum(r["xy"][-1][1] >= -1.5 for r in records) / n,  # the ego's centre past the highway's lower edge
        "mean_final_offset": float(np.mean([abs(r["xy"][-1][1]) for r in records])),  # |y − y_1| at T (m)
        "collisions": count("collided") / n,
        "road_violations": count("off_road") / n,
        "behind_conflict_vehicle": sum(r["behind"] == conflict for r in records) / n,
        "ahead_of_conflict_vehicle": sum(r["ahead_of"] == conflict for r in records) / n,
        "trials_with_infeasible_steps": sum(r["infeasible_steps"] > 0 for r in records) / n,
    }


def run(ctx: StudyContext) -> StudyResult:
    cfg = dict(ctx.config)
    n = ctx.n_trials(cfg["trials"])
    seeds = trial_seeds(ctx.seed, n)
    # the records belong to this config, seed and η file (η sets every RA-CBF margin)
    eta = load_yaml(configs_dir() / cfg["eta_config"]) if cfg.get("eta_config") else {}
    store = TrialStore(ctx.out_dir / "trials.jsonl", config_fingerprint({**cfg, "eta_file": eta}, ctx.seed))
    # trial-major order: a run stopped early holds the same first trials of every configuration
    keys = [{"config": c["name"], "trial": i, "seed": seeds[i]} for i in range(n) for c in cfg["configurations"]]
    records = run_trials(keys, functools.partial(run_trial, cfg=cfg), store, workers=ctx.workers, desc="highway-merge")
    rows, by_config = [], {}
    for c in cfg["configurations"]:
        env_cfg = _full_env_config(cfg, c)
        recs = [r for r in records if r["key"]["config"] == c["name"]]
        by_config[c["name"]] = recs
        rows.append(summarize(c["name"], recs, design_risk(env_cfg, int(env_cfg["n_vehicles"])), int(env_cfg["conflict_vehicle"])))
    table = format_table(
        rows,
        [
            ("configuration", "configuration", "s"),
            ("specified_rho", "ρ spec.", ".4f"),
            ("measured_rho", "ρ meas.", ".4f"),
            ("safe_merges", "safe merges", ".3f"),
            ("on_highway_at_T", "on highway", ".3f"),
            ("mean_final_offset", "|y| at T", ".2f"),
            ("collisions", "collisions", ".3f"),
            ("road_violations", "road viol.", ".3f"),
            ("behind_conflict_vehicle", "behind veh. 2", ".3f"),
            ("ahead_of_conflict_vehicle", "ahead of veh. 2", ".3f"),
            ("trials_with_infeasible_steps", "infeasible", ".3f"),
        ],
        title=f"Highway merge, RA-CBF ({n} trials per configuration)",
    )
    tables = risk_tables(_full_env_config(cfg, cfg["configurations"][0]), cfg)
    figures = make_figures(ctx.out_dir, cfg, by_config, n)
    return StudyResult(rows=rows, table=table + "\n\n" + tables["text"], trials=n * len(cfg["configurations"]), figures=figures, extra={"tables": tables["data"]})


def _full_env_config(cfg: dict, configuration: dict) -> dict:
    from safe_envs.scenarios.highway_merge import HighwayMergeEnv

    return merge_config(HighwayMergeEnv.default_config(), env_config(cfg, configuration))


def risk_tables(env_cfg: dict, cfg: dict) -> dict:
    """Tables 5.3 (η_i), 5.4 (ρ_i of (5.23)) and 5.5 (ρ_{d,i}) as this configuration uses them."""
    from wrappers.cbf.stochastic import level_risk_bounds

    levels = env_cfg["filter_facts"]["risk_aware"]["levels"]
    T = float(env_cfg["horizon"])
    gammas = load_yaml(configs_dir() / cfg["eta_config"]).get("gamma", {}) if cfg.get("eta_config") else {}
    data = {}
    lines = []
    for kind in ("road", "collision"):
        eta = env_cfg["risk"][kind]["eta"]
        gamma = float(gammas.get(kind, 0.0))
        rho = level_risk_bounds([gamma, *levels], eta, T).tolist()
        data[kind] = {"eta": eta, "rho_min": rho, "rho_d": env_cfg["risk"][kind]["rho_d"], "gamma": gamma}
    header = " " * 10 + "  ".join(f"{'μ=' + format(m, '.1f'):>10}" for m in levels)
    for title, field in (("Table 5.3: η_i", "eta"), ("Table 5.4: ρ_i (5.23)", "rho_min"), ("Table 5.5: ρ_d,i", "rho_d")):
        lines += [title, header]
        for kind in ("road", "collision"):
            lines.append(f"{kind:<10}" + "  ".join(f"{v:>10.4g}" for v in data[kind][field]))
        lines.append("")
    return {"text": "\n".join(lines), "data": data}


# ------------------------------------------------------------------------------------ figures
def make_figures(out: Path, cfg: dict, by_config: dict[str, list[dict]], n: int) -> list[Path]:
    figures = []
    first = cfg["configurations"][0]
    recs = by_config[first["name"]]
    k = min(int(cfg["highlight_trial"]), len(recs) - 1)
    figures.append(snapshot_figure(out / "fig5_3_snapshots.png", cfg, first, recs[k]["key"]["seed"]))
    dt = float(_full_env_config(cfg, first)["dt"]) * int(cfg["record_every"])
    figures.append(inputs_figure(out / "fig5_4_inputs.png", recs, k, dt, _full_env_config(cfg, first)))
    for c in cfg["configurations"]:
        slug = c["name"].replace("<=", "le").replace(".", "p").replace(" ", "_")
        figures.append(trajectories_figure(out / f"fig5_5_trajectories_{slug}.png", by_config[c["name"]], _full_env_config(cfg, c), c["name"]))
    return figures


def snapshot_figure(path: Path, cfg: dict, configuration: dict, seed: int) -> Path:
    """Fig. 5.3: highway-env frames of the highlighted trial at the configured times (re-run on highway-env)."""
    from safe_envs.traffic.render import render_traffic

    env, policy = make_env(env_config(cfg, configuration), "highway-env", "ra-cbf")
    base = env.unwrapped
    env.reset(seed=seed)
    times = [float(t) for t in cfg["snapshot_times"]]
    frames = {}
    centre = (-40.0, 0.0)
    while True:
        for t in times:
            if t not in frames and base.t >= t - 1e-9:
                frames[t] = render_traffic(base.traffic, centre, size=(1200, 160), scaling=6.0)
        if len(frames) == len(times):
            break
        _, _, term, trunc, _ = env.step(policy.act(base.state, base.t))
        if term or trunc:
            frames.setdefault(times[-1], render_traffic(base.traffic, centre, size=(1200, 160), scaling=6.0))
            break
    fig, axes = new_figure(len(times), 1, size=(10.0, 1.7 * len(times)))
    for ax, t in zip(axes[:, 0], times):
        ax.imshow(frames[t])
        ax.set_title(f"t = {t:.1f} s (ego blue, highway vehicles red)", fontsize=9)
        ax.set_axis_off()
    return save_figure(fig, path)


def inputs_figure(path: Path, recs: list[dict], k: int, dt: float, env_cfg: dict) -> Path:
    """Fig. 5.4: ω and a of the highlighted trial (H) over those of all other trials (R)."""
    fig, axes = new_figure(2, 1, size=(7.0, 5.0))
    bounds = (float(env_cfg["omega_max"]), float(env_cfg["accel_max"]))
    for j, (ax, label) in enumerate(zip(axes[:, 0], ("ω [rad/s]", "a [m/s²]"))):
        for i, r in enumerate(recs):
            if i != k:
                u = np.asarray(r["u"])
                ax.plot(np.arange(len(u)) * dt, u[:, j], color="0.6", lw=0.4, alpha=0.3)
        u = np.asarray(recs[k]["u"])
        ax.plot(np.arange(len(u)) * dt, u[:, j], color="tab:blue", lw=1.5, label=f"{label.split()[0]}_H")
        ax.plot([], [], color="0.6", label=f"{label.split()[0]}_R")
        for b in (-bounds[j], bounds[j]):
            ax.axhline(b, color="k", ls="--", lw=0.8)
        ax.set_ylabel(label)
        ax.legend(fontsize=8, loc="upper right")
    axes[1, 0].set_xlabel("t [s]")
    return save_figure(fig, path)


def trajectories_figure(path: Path, recs: list[dict], env_cfg: dict, title: str) -> Path:
    """Fig. 5.5: every trial's ego path on the road (lane edges and the ramp drawn)."""
    fig, axes = new_figure(1, 1, size=(10.0, 3.2))
    ax = axes[0, 0]
    w = float(env_cfg["lane_width"])
    lo, hi = sorted(float(y) for y in env_cfg["lane_centres"])
    xs = np.array([-110.0, 40.0])
    for y in (lo - w / 2, lo + w / 2, hi + w / 2):
        ax.plot(xs, [y, y], color="k", lw=0.8)
    th = math.radians(float(env_cfg["ramp_angle_deg"]))
    xr = np.array([-110.0, 0.0])
    for side in (-1, 1):
        ax.plot(xr, lo + xr * math.tan(th) + side * w / (2 * math.cos(th)), color="k", lw=0.8)
    for r in recs:
        xy = np.asarray(r["xy"])
        colour = "tab:red" if r["collided"] else ("tab:orange" if r["off_road"] else "tab:blue")
        ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=0.5, alpha=0.4)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"RA-CBF ego trajectories, {title} (blue safe, orange off-road, red collision)", fontsize=9)
    return save_figure(fig, path)
