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
  # ablation of the code's b_{2c+1} forms (docs/sources.md §7–8), on the thesis's constraint forms and α(H) = H:
  # its b_{2c+1} term log(y)/y⁵, y = −b − 1e-6, in Φ (6.34); its b_{2c+1} built with 1.0·H³; the 1-D code's row scaling
  - {label: C-CBF + code b3 barrier, filter: c-cbf, options: {adaptation: {viability_barrier: code, barrier_power: 5.0, barrier_epsilon: 1.0e-6}}}
  - {label: C-CBF + code b3 alpha, filter: c-cbf, options: {adaptation: {viability_alpha: "cubic:1.0"}}}
  - {label: C-CBF + row scaling, filter: c-cbf, options: {row_scaling: viability}}
  # the code-forms + QP multiplier controller with the code's b_{2c+1} forms too (all named code options at once)
  - label: C-CBF (all code options)
    filter: c-cbf
    env: {obstacle_scales: [3, 9, 9, 3, 3], limit_scale: 5.0, reach_shrink: linear}
    options:
      alpha: "power5:0.9"
      alpha_multiplier: {target: 0.9, weight: 50.0}
      control_weights: [1.0, 10.0]
      row_scaling: viability
      adaptation: {viability_barrier: code, barrier_power: 5.0, barrier_epsilon: 1.0e-6, viability_alpha: "cubic:1.0"}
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
