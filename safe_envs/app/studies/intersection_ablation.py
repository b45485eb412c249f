"""``safe-envs reproduce intersection-ablation`` — which author-code setting moves which metric of Tables 2.1–2.2.

Starting from the thesis-text profile (``configs/intersection.yaml``), each row switches exactly
one setting of the author-code profile (docs/intersection.md §Author-code profile) and runs the
intersection study on the same paired initial-condition seeds; ``baseline`` switches none. Each
setting's trials go to ``OUT/<setting>/trials.jsonl`` (resumable per setting).
"""

from __future__ import annotations

import math

from safe_envs.app.studies import intersection
from safe_envs.app.studies.base import StudyContext, StudyResult, config_fingerprint, format_table, load_study_config
from safe_envs.config import merge_config
from safe_envs.errors import ConfigError

_SLACK = {"max": 1.0, "weight": 96.2361}  # s ∈ [0, 1], cost Σ(a − a⁰)²/9.81² + Σs²

#: setting → overrides of the thesis-text study config that switch it to the author's value
SETTINGS: dict[str, dict] = {
    "baseline": {},
    "nominal": {"agent": {"name": "ailon-fxts", "first_T": 0.1}, "env": {"omega_max": 4.0 * math.pi}},
    "qp_accel_bound": {"env": {"accel_max": 1000.0, "agent": {"accel_limit": 9.81}}},
    "ic_redraw": {"env": {"reject_predicted_collisions": False}, "redraw_on_first_qp_failure": True},
    "end_on_qp_failure": {"stop_on_infeasible": True},
    "deadlock_timeout": {"deadlock_rule": "timeout", "env": {"terminate_on_deadlock": False}},
    "ff_alpha_h0": {"controllers": ["ff-cbf"], "filters": {"ff-cbf": {"alpha_mode": "h0_scaled"}}},
    "rff_kept_rate": {"controllers": ["rff-cbf"], "filters": {"rff-cbf": {"relaxation": {"saturated_rate": "kept"}}}},
    "speed_slack": {
        "controllers": ["e-cbf", "ff-cbf", "rff-cbf"],
        "env": {"speed_constraint": "linear"},
        "filters": {c: {"speed_slack": _SLACK} for c in ("e-cbf", "ff-cbf", "rff-cbf")},
    },
    "vehicle4_cost": {"qp_zero_target_vehicles": [3]},
    "vehicle4_non_communicating": {"non_communicating_vehicles": [3]},
}


def run(ctx: StudyContext) -> StudyResult:
    cfg = ctx.config
    unknown = [s for s in cfg["settings"] if s not in SETTINGS]
    if unknown:
        raise ConfigError(f"unknown ablation settings {unknown}; available: {list(SETTINGS)}")
    base = load_study_config("intersection", cfg.get("base_config"))
    base = merge_config(base, {"scenarios": cfg["scenarios"], "figures": False}, strict=False)
    rows, trials = [], 0
    for setting in cfg["settings"]:
        sub_cfg = merge_config(base, SETTINGS[setting], where=f"ablation setting {setting}")
        sub = StudyContext(
            name=ctx.name, config=sub_cfg, out_dir=ctx.out_dir / setting, trials=ctx.n_trials(cfg["trials"]),
            seed=ctx.seed, workers=ctx.workers, quick=ctx.quick, fingerprint=config_fingerprint(sub_cfg, ctx.seed),
        )
        sub.out_dir.mkdir(parents=True, exist_ok=True)
        result = intersection.run(sub)
        trials += result.trials
        rows += [{"setting": setting, **row} for row in result.rows]
    tables = []
    for scenario in cfg["scenarios"]:
        tables.append(
            format_table(
                [dict(r, label=intersection.CBF_LABELS.get(r["cbf"], r["cbf"])) for r in rows if r["scenario"] == scenario],
                [
                    ("setting", "author setting switched on", "s"),
                    ("label", "CBF", "s"),
                    ("success", "Success", ".3f"),
                    ("feasible", "Feas.", ".3f"),
                    ("deadlock", "DLock", ".3f"),
                    ("unsafe", "Unsafe", ".3f"),
                    ("avg_time", "Avg. Time [s]", ".2f"),
                    ("rejected_ics", "Rejected ICs", "d"),
                ],
                title=f"Ablation, {scenario} (N = {ctx.n_trials(cfg['trials'])} per row)",
            )
        )
    return StudyResult(rows=rows, table="\n\n".join(tables), trials=trials)
