# Thesis §3.4.2 (constant wind, Figs 3.5–3.8) and §4.4.1 (gusts) quadrotor study.
# Scenario numbers (Hummingbird, wind, C_d, Θ, c_z, limits, Δt, horizon) are the env's
# default_config(): safe_envs/scenarios/quadrotor.py; estimator gains are the SP defaults
# (wrappers/estimators/state_predictor.py). docs/quadrotor.md gives every number's source.
study: quadrotor
seed: 0
env: {}                          # overrides of QuadrotorLemniscateEnv.default_config() for every run
settle_tolerance: 0.01           # ‖Ĉ_d − C_d‖∞ below which an estimate counts as settled
# run label → {filter, options (filter options), env (env overrides for this run)}
runs:
  SP-CW: {filter: sp-cbf}
  0-CW: {filter: sp-cbf, options: {adaptation: none}}
  SP-WG: {filter: sp-cbf, env: {wind: gusts}}
  RB-WG: {filter: robust-cbf, env: {wind: gusts}}
quick:
  env: {dt: 0.001, horizon: 1.5}
