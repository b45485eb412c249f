# Thesis §6.4.1.2: the bicycle reach-avoid scenario. Scenario numbers and the published C-CBF gains
# are the env's default_config() (safe_envs/scenarios/bicycle_reach_avoid.py); the baselines' gain
# levels are wrappers/builders/consolidated.py HO_CBF_LEVELS / E_CBF_LEVELS (docs/consolidated.md).
study: reach-avoid
seed: 0
controllers:
  - {label: C-CBF, filter: c-cbf}
  # the author's code's constraint forms (obstacle gains 3/9, speed/slip ×5, linear shrink) — not the thesis's
  - {label: C-CBF (code forms), filter: c-cbf, env: {obstacle_scales: [3, 9, 9, 3, 3], limit_scale: 5.0, reach_shrink: linear}}
  # ... plus the code's QP: α(H) = 0.9·H⁵ times a QP multiplier a ≥ 0 (target 0.9, weight 50), control weights (1, 10)
  - label: C-CBF (code forms + QP multiplier)
    filter: c-cbf
    env: {obstacle_scales: [3, 9, 9, 3, 3], limit_scale: 5.0, reach_shrink: linear}
    options: {alpha: "power5:0.9", alpha_multiplier: {target: 0.9, weight: 50.0}, control_weights: [1.0, 10.0]}
  - {label: HO-CBF-1, filter: ho-cbf, options: {level: 1}}
  - {label: HO-CBF-2, filter: ho-cbf, options: {level: 2}}
  - {label: HO-CBF-3, filter: ho-cbf, options: {level: 3}}
  - {label: HO-CBF-4, filter: ho-cbf, options: {level: 4}}
  - {label: E-CBF-1, filter: e-cbf, options: {level: 1}}
  - {label: E-CBF-2, filter: e-cbf, options: {level: 2}}
  - {label: E-CBF-3, filter: e-cbf, options: {level: 3}}
  - {label: E-CBF-4, filter: e-cbf, options: {level: 4}}
env: {}
quick:
  env: {horizon: 0.1}
