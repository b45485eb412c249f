# Sensitivity of the reach-avoid C-CBF rows to a perturbation at the scale of floating-point round-off:
# the initial heading atan2(y_g, x_g) moved by ±1e-6 rad (`initial_heading_offset`), every C-CBF
# controller of configs/reach-avoid.yaml otherwise unchanged (not a thesis experiment; docs/consolidated.md
# §Measured). Run: safe-envs reproduce reach-avoid --config configs/reach-avoid-perturbed.yaml --out results/reach-avoid-perturbed
study: reach-avoid
seed: 0
code_forms: &code_forms {obstacle_scales: [3, 9, 9, 3, 3], limit_scale: 5.0, reach_shrink: linear}
multiplier: &multiplier {alpha: "power5:0.9", alpha_multiplier: {target: 0.9, weight: 50.0}, control_weights: [1.0, 10.0]}
all_code: &all_code
  alpha: "power5:0.9"
  alpha_multiplier: {target: 0.9, weight: 50.0}
  control_weights: [1.0, 10.0]
  row_scaling: viability
  adaptation: {viability_barrier: code, barrier_power: 5.0, barrier_epsilon: 1.0e-6, viability_alpha: "cubic:1.0"}
code_b3: &code_b3 {adaptation: {viability_barrier: code, barrier_power: 5.0, barrier_epsilon: 1.0e-6}}
controllers:
  - {label: C-CBF δψ=-1e-6, filter: c-cbf, env: {initial_heading_offset: -1.0e-6}}
  - {label: C-CBF δψ=+1e-6, filter: c-cbf, env: {initial_heading_offset: 1.0e-6}}
  - {label: C-CBF (code forms) δψ=-1e-6, filter: c-cbf, env: {<<: *code_forms, initial_heading_offset: -1.0e-6}}
  - {label: C-CBF (code forms) δψ=+1e-6, filter: c-cbf, env: {<<: *code_forms, initial_heading_offset: 1.0e-6}}
  - {label: C-CBF (code forms + QP multiplier) δψ=-1e-6, filter: c-cbf, env: {<<: *code_forms, initial_heading_offset: -1.0e-6}, options: *multiplier}
  - {label: C-CBF (code forms + QP multiplier) δψ=+1e-6, filter: c-cbf, env: {<<: *code_forms, initial_heading_offset: 1.0e-6}, options: *multiplier}
  - {label: C-CBF + code b3 barrier δψ=-1e-6, filter: c-cbf, env: {initial_heading_offset: -1.0e-6}, options: *code_b3}
  - {label: C-CBF + code b3 barrier δψ=+1e-6, filter: c-cbf, env: {initial_heading_offset: 1.0e-6}, options: *code_b3}
  - {label: C-CBF (all code options) δψ=-1e-6, filter: c-cbf, env: {<<: *code_forms, initial_heading_offset: -1.0e-6}, options: *all_code}
  - {label: C-CBF (all code options) δψ=+1e-6, filter: c-cbf, env: {<<: *code_forms, initial_heading_offset: 1.0e-6}, options: *all_code}
env: {}
quick:
  env: {horizon: 0.1}
