"""``safe-envs reproduce intersection`` — thesis §2.3.1, Tables 2.1–2.2 and Figs 2.3–2.4.

For each scenario (``straight``, ``left_turn``) and centralized controller (``cbf`` = 0-CBF,
``ff-cbf``, ``rff-cbf``) it runs N trials of ``Intersection-v0`` with the Appendix-A LQR nominal
and the filter's centralized QP (2.26)–(2.28). Trial k of a scenario uses the same random initial
condition under every controller (a paired comparison).

Two profiles (docs/intersection.md): ``configs/intersection.yaml`` is the thesis as written;
``configs/intersection-author.yaml`` (also ``safe-envs reproduce intersection-author``) the thesis as
the author's table code computed it, every difference a key of its own: ``agent`` (the nominal),
``redraw_on_first_qp_failure``, ``stop_on_infeasible``, ``deadlock_rule``,
``qp_zero_target_vehicles`` and ``non_communicating_vehicles`` (see
:mod:`safe_envs.app.studies.intersection_qp_roles`), plus env and filter options.

Metrics, exactly as §2.3.1:

* Success — all vehicles exit at their desired location (over all trials);
* Feas.   — the QP was feasible at every step;
* DLock   — all vehicles stopped and remained stopped for 3 s (``deadlock_rule: stopped``), or the
  author's timeout rule (``timeout``);
* Unsafe  — h0_ij < 0 for some pair at some step;
* Avg. Time — the time at which the final vehicle reached its exit, averaged over successful trials;

plus the number of initial conditions rejected for violating Assumption 2.1, or redrawn because the
first QP failed (summed over the row).
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import gymnasium as gym
import numpy as np

from safe_envs.errors import ConfigError
from safe_envs.app.plotting import new_figure, save_figure
from safe_envs.app.studies.base import StudyContext, StudyResult, format_table, run_trials

ENV_ID = "safe_envs/Intersection-v0"
DEADLOCK_RULES = ("stopped", "timeout")
CBF_LABELS = {
    "cbf": "h_ij = h0_ij (0-CBF)",
    "e-cbf": "h_ij = h0_ij (0-CBF, e-cbf)",
    "ff-cbf": "h_ij = h_tau,ij (FF-CBF)",
    "rff-cbf": "h_ij = H_ij (RFF-CBF)",
}

def trial_seed(seed: int, trial: int) -> int:
    """Seed of trial ``trial``: the same initial condition for every controller of a scenario."""
    return int(np.random.SeedSequence([int(seed), int(trial)]).generate_state(1)[0])


def _setup(scenario: str, controller: str, env_overrides: dict, filter_options: dict, agent: dict | None, roles: dict):
    """The (filtered env, nominal policy, QP roles) of a row; built once per process, trials reuse it via reset(seed)."""
    return _cached_setup(json.dumps([scenario, controller, env_overrides, filter_options, agent, roles], sort_keys=True))


@functools.lru_cache(maxsize=16)
def _cached_setup(key: str):
    import safe_envs  # noqa: F401  (registers the ids in worker processes)
    from agents.registry import make_agent
    from safe_envs.app.studies.intersection_qp_roles import CentralizedQPRoles
    from wrappers.registry import make_filter

    scenario, controller, env_overrides, filter_options, agent, roles = json.loads(key)
    env = gym.make(ENV_ID, disable_env_checker=True, scenario=scenario, **env_overrides)
    env = make_filter(env, controller, record_timing=False, **filter_options.get(controller, {}))
    agent = dict(agent or {})
    policy = make_agent(agent.pop("name", None), env, **agent)
    return env, policy, CentralizedQPRoles(env, roles.get("zero_target", ()), roles.get("non_communicating", ()))


def _first_qp_optimal(env, policy, qp_roles) -> bool:
    """Whether the QP(s) of the first step solve at the current initial state (the step is not taken)."""
    base = env.unwrapped
    u0 = policy.act(base.state, base.t)
    _, diag = qp_roles.control(base.t, base.state, u0) if qp_roles.active else env.filter(base.t, base.state, u0)
    policy.reset()  # the check must leave a stateful nominal (the author's reference) as it found it
    return diag["status"] == "optimal"


def simulate(
    key: dict,
    env_overrides: dict,
    filter_options: dict,
    stop_on_infeasible: bool,
    record: bool = False,
    agent: dict | None = None,
    roles: dict | None = None,
    redraw_on_first_qp_failure: bool = False,
) -> dict:
    """One trial; with ``record`` also the time series for the figures.

    ``redraw_on_first_qp_failure``: the author's IC rule — while the first step's QP fails, draw a new
    initial condition (the env's generator continues, so redraws are reproducible from the seed).
    """
    env, policy, qp_roles = _setup(key["scenario"], key["cbf"], env_overrides, filter_options, agent, roles or {})
    base = env.unwrapped
    _, info = env.reset(seed=key["seed"])
    policy.reset()
    redrawn = 0
    while redraw_on_first_qp_failure and not _first_qp_optimal(env, policy, qp_roles):
        redrawn += 1
        if redrawn > int(base.config["max_resamples"]):
            raise ConfigError(f"no initial condition with a feasible first QP in {base.config['max_resamples']} draws")
        _, info = env.reset()
    step = qp_roles.step if qp_roles.active else env.step
    pairs = [n for n in base.safety_spec.names if n.startswith("h0_")]
    min_h0 = min(info["constraints"][n] for n in pairs)
    feasible, infeasible_steps = True, 0
    series = {"t": [0.0], "states": [base.state], "u": [], "H": [], "h0": [[info["constraints"][n] for n in pairs]]}
    done = False
    while not done:
        u = policy.act(base.state, base.t)
        _, _, term, trunc, info = step(u)
        done = term or trunc
        constraints = info["constraints"]
        h0 = [constraints[n] for n in pairs]
        min_h0 = min(min_h0, min(h0))
        status = info["safety"]["status"]
        if record:
            series["t"].append(base.t)
            series["states"].append(base.state)
            series["u"].append(info["safety"]["u_safe"])
            series["h0"].append(h0)
            conds = info["safety"]["conditions"]
            series["H"].append([conds[f"{key['cbf']}:{n}"]["value"] if f"{key['cbf']}:{n}" in conds else np.nan for n in pairs])
        if status != "optimal":
            feasible = False
            infeasible_steps += 1
            if stop_on_infeasible:
                break
    success = bool(info["success"])
    exit_times = info["exit_times"]
    result = {
        "success": success,
        "feasible": feasible,
        "stopped_deadlock": bool(info["deadlock"]),
        "timeout": bool(not success and base.steps >= base.max_steps),
        "unsafe": bool(min_h0 < 0.0),
        "min_h0": float(min_h0),
        "end_time": float(base.t),
        "final_exit_time": float(max(exit_times)) if success else None,
        "infeasible_steps": infeasible_steps,
        "rejected_ics": int(info["rejected_ics"]),
        "redrawn_ics": redrawn,
    }
    if record:
        result["series"] = {k: np.asarray(v, dtype=float) for k, v in series.items()}
        result["pairs"] = pairs
    return result


def run_one(key: dict, **options) -> dict:
    """The per-trial record (module-level, so joblib can send it to worker processes)."""
    return simulate(key, **options)


def summarize(records: list[dict], deadlock_rule: str) -> dict:
    """One table row from a row's trial records (§2.3.1 metrics)."""
    n = len(records)
    dl_key = "stopped_deadlock" if deadlock_rule == "stopped" else "timeout"
    times = [r["final_exit_time"] for r in records if r["success"]]
    return {
        "success": sum(r["success"] for r in records) / n,
        "feasible": sum(r["feasible"] for r in records) / n,
        "deadlock": sum(r[dl_key] for r in records) / n,
        "unsafe": sum(r["unsafe"] for r in records) / n,
        "avg_time": float(np.mean(times)) if times else None,
        "rejected_ics": int(sum(r["rejected_ics"] + r.get("redrawn_ics", 0) for r in records)),
    }


def run(ctx: StudyContext) -> StudyResult:
    cfg = ctx.config
    if cfg["deadlock_rule"] not in DEADLOCK_RULES:
        raise ConfigError(f"deadlock_rule must be one of {DEADLOCK_RULES}, got {cfg['deadlock_rule']!r}")
    n = ctx.n_trials(cfg["trials"])
    keys = [
        {"scenario": s, "cbf": c, "trial": k, "seed": trial_seed(ctx.seed, k)}
        for s in cfg["scenarios"]
        for c in cfg["controllers"]
        for k in range(n)
    ]
    options = dict(
        env_overrides=cfg.get("env", {}),
        filter_options=cfg.get("filters", {}),
        stop_on_infeasible=bool(cfg["stop_on_infeasible"]),
        agent=cfg.get("agent"),
        roles={"zero_target": list(cfg.get("qp_zero_target_vehicles", [])), "non_communicating": list(cfg.get("non_communicating_vehicles", []))},
        redraw_on_first_qp_failure=bool(cfg.get("redraw_on_first_qp_failure", False)),
    )
    fn = functools.partial(run_one, **options)
    records = run_trials(keys, fn, ctx.trial_store("trials.jsonl"), workers=ctx.workers, desc="intersection")
    rows, tables = [], []
    for scenario in cfg["scenarios"]:
        for controller in cfg["controllers"]:
            sub = [r for r in records if r["key"]["scenario"] == scenario and r["key"]["cbf"] == controller]
            rows.append({"scenario": scenario, "cbf": controller, **summarize(sub, cfg["deadlock_rule"])})
        number = "2.1" if scenario == "straight" else "2.2"
        title = f"Table {number}: Controller Performance – {'All Proceed Straight' if scenario == 'straight' else 'One Left Turn'} (N = {n})"
        tables.append(
            format_table(
                [dict(r, label=CBF_LABELS.get(r["cbf"], r["cbf"])) for r in rows if r["scenario"] == scenario],
                [
                    ("label", "CBF", "s"),
                    ("success", "Success", ".3f"),
                    ("feasible", "Feas.", ".3f"),
                    ("deadlock", "DLock", ".3f"),
                    ("unsafe", "Unsafe", ".3f"),
                    ("avg_time", "Avg. Time [s]", ".2f"),
                    ("rejected_ics", "Rejected ICs", "d"),
                ],
                title=title,
            )
        )
    figures = make_figures(ctx.out_dir, records, options, list(cfg["controllers"])) if cfg.get("figures", True) else []
    return StudyResult(rows=rows, table="\n\n".join(tables), trials=len(records), figures=figures)


# ---------------------------------------------------------------------------------------- figures
def _pick(records, scenario_order, controller, predicate):
    for scenario in scenario_order:
        for r in records:
            if r["key"]["cbf"] == controller and r["key"]["scenario"] == scenario and predicate(r):
                return r["key"]
    return None


def _paths(ax, series, title):
    states = series["states"]
    for i in range(states.shape[1] // 5):
        line = ax.plot(states[:, 5 * i], states[:, 5 * i + 1], lw=1.5, label=f"vehicle {i + 1}")[0]
        ax.plot(states[0, 5 * i], states[0, 5 * i + 1], "o", color=line.get_color())
        ax.plot(states[-1, 5 * i], states[-1, 5 * i + 1], "s", color=line.get_color())
    ax.plot([], [], "o", color="0.3", ls="none", label="start")
    ax.plot([], [], "s", color="0.3", ls="none", label="end")
    for s in (-3.0, 3.0):
        ax.axhline(s, color="0.6", lw=0.8)
        ax.axvline(s, color="0.6", lw=0.8)
    ax.set_xlim(-20, 20)
    ax.set_ylim(-20, 20)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)


def _sub(i: int) -> str:
    return str(i).translate(str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉"))


def _empty(ax, text):
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])


def make_figures(out_dir: Path, records: list[dict], options: dict, controllers: list[str]) -> list[Path]:
    """Fig 2.3 (a 0-CBF deadlock, an FF-CBF infeasibility) and Fig 2.4 (a successful RFF trial)."""
    order = ("left_turn", "straight")
    rerun = functools.partial(simulate, record=True, **options)
    fig, axes = new_figure(1, 2, size=(10, 5))
    zero_cbf = next((c for c in controllers if c in ("cbf", "e-cbf")), "cbf")
    deadlock = _pick(records, order, zero_cbf, lambda r: r["stopped_deadlock"] or r["timeout"])
    infeasible = _pick(records, order, "ff-cbf", lambda r: not r["feasible"])
    for ax, key, what in ((axes[0][0], deadlock, "(a) 0-CBF deadlock"), (axes[0][1], infeasible, "(b) FF-CBF infeasibility")):
        if key is None:
            _empty(ax, f"{what}:\nno such trial in this run")
        else:
            _paths(ax, rerun(key)["series"], f"{what}: {key['scenario']}, trial {key['trial']}")
    paths = [save_figure(fig, out_dir / "fig2_3_paths.png")]

    fig, axes = new_figure(1, 3, size=(16, 4.8))
    success = _pick(records, order, "rff-cbf", lambda r: r["success"])
    if success is None:
        for ax in axes[0]:
            _empty(ax, "no successful RFF-CBF trial in this run")
    else:
        rec = rerun(success)
        s = rec["series"]
        ax_u, ax_h, ax_p = axes[0]
        t = s["t"]
        for i in range(s["u"].shape[1] // 2):
            line = ax_u.plot(t[1:], s["u"][:, 2 * i + 1], lw=1.2, label=f"a{_sub(i + 1)}")[0]
            ax_u.plot(t[1:], s["u"][:, 2 * i], lw=0.8, ls="--", color=line.get_color(), label=f"ω{_sub(i + 1)}")
        ax_u.set_title("(a) RFF-CBF controls", fontsize=9)
        ax_u.set_xlabel("t [s]")
        ax_u.set_ylabel("a [m/s²] (solid), ω [rad/s] (dashed)")
        for k, name in enumerate(rec["pairs"]):
            ij = name[3:].replace("_", "")
            label = "".join(str(int(c) + 1) for c in ij)
            line = ax_h.plot(t[1:], s["H"][:, k], lw=1.2, label=f"H ({label})")[0]
            ax_h.plot(t, s["h0"][:, k], lw=0.8, ls="--", color=line.get_color(), label=f"h0 ({label})")
        ax_h.axhline(0.0, color="k", lw=0.8)
        ax_h.set_yscale("symlog")
        ax_h.set_title("(b) RFF-CBF values", fontsize=9)
        ax_h.set_xlabel("t [s]")
        ax_h.set_ylabel("H (solid), h0 (dashed) [m²], symlog")
        for ax in (ax_u, ax_h):  # below the axes: the data stays uncovered
            ax.legend(fontsize=6, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.14))
        _paths(ax_p, s, f"(c) RFF-CBF paths: {success['scenario']}, trial {success['trial']}")
    paths.append(save_figure(fig, out_dir / "fig2_4_rff_trial.png"))
    return paths
