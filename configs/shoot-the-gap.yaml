# Thesis §3.4.1 "Shoot the Gap" comparative study (Figs 3.1–3.4).
# Scenario numbers (dynamics, ellipses, CLF, QP weights) are the env's default_config():
# safe_envs/scenarios/shoot_the_gap.py. This file says what the study runs.
study: shoot-the-gap
seed: 0
regressors: [full_rank, rank_deficient]
controllers: [blr, cbf]          # filter names; each runs the thesis's minimum-norm CLF-CBF-QP (3.60)
env: {}                          # overrides of ShootTheGapEnv.default_config()
filters: {}                      # per-controller option overrides, e.g. {blr: {solver: clarabel}}
quick:
  env: {dt: 0.001, horizon: 1.0}
