# Thesis §6.4.1.1: the 1-D potential-well system (6.54) under the C-CBF-QP (6.46) with the
# predictor-corrector adaptation (6.35). Scenario numbers and the published C-CBF gains are the
# env's default_config() (safe_envs/scenarios/potential_well.py); this file says what the study runs.
study: potential-well
seed: 0
gammas: [0.01, 0.1, 1.0]         # α(H) = γH³
thetas: [0.0, 3.141592653589793] # x* = 4 sin(2πt/5 + θ)
# c-cbf option sets run besides "thesis" (the published gains); not thesis values — reported as such
variants:
  # the author's 1-D code's viability function b_{2c+1} = −1 + Σ e^{−v_i} (docs/consolidated.md §Departures)
  code-viability: {adaptation: {viability_form: per-constraint}}
  gain-1: {adaptation: {gain: 1.0}, substeps: 5}   # thesis (6.40) with P = I instead of 100I, ẇ in 5 sub-steps
  # ablation of the 1-D code's other two forms (docs/sources.md §7), each alone on the thesis's (6.40), then all three:
  code-barrier: {adaptation: {viability_barrier: code}}   # b_{2c+1} term log(y)/y³, y = −b − 0.1, in Φ (6.34)
  code-row-scaling: {row_scaling: viability}              # the C-CBF row divided by max(1e-6, |b_{2c+1}|)
  code-all: {adaptation: {viability_form: per-constraint, viability_barrier: code}, row_scaling: viability}
abort_box: 3.0                   # stop a run once |x| > 3 (past a well the state escapes to ±∞)
env: {}
quick:
  gammas: [0.1]
  thetas: [0.0]
  env: {horizon: 0.3}
