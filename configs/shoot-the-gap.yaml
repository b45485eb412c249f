# Thesis §3.4.1 "Shoot the Gap" comparative study (Table 3.1, Figs 3.1–3.4).
# Scenario numbers (dynamics, ellipses, CLF, QP weights) are the env's default_config():
# safe_envs/scenarios/shoot_the_gap.py; each controller's own gains are its builder's defaults
# (wrappers/builders_adaptive.py, docs/sources.md §3.3–3.6). This file says what the study runs.
study: shoot-the-gap
seed: 0
regressors: [full_rank, rank_deficient]
# filter names; each runs the thesis's minimum-norm CLF-CBF-QP (3.60) with its own treatment of θ
controllers: [blr, lop, lsm, tay, zha, bla, pro]
env: {}                          # overrides of ShootTheGapEnv.default_config()
filters: {}                      # per-controller option overrides, e.g. {bla: {estimator_options: {filter_init: state}}}
settle_tolerance: 0.01           # ‖θ̃_R‖∞ below which an estimate counts as settled
# robustness sweep (beyond the thesis): x₀ uniform in the box (kept if min h > 0.05), θ* uniform in Θ
sweep:
  runs: 10                       # per controller and regressor (--trials overrides)
  initial_state_box: [[1.5, -3.0], [3.0, -1.0]]
  # θ* box (null: all of Θ = [−10, 10]²). Over all of Θ the disturbance |Δ_F θ*| reaches
  # 1.67·10 ≫ ū = 2.5 and no controller can be safe; ±1.4 keeps |Δ_F θ*|∞ ≤ 2.33 < ū, the regime
  # of the thesis's θ* = (−1, 1). It does not do so for Δ_D: |Δ_D θ*|∞ = ½|x|·|θ₁ + 2θ₂| reaches
  # 6.3 at x = 3, so some rank-deficient draws exceed ū (see docs/fixed_time.md)
  theta_box: [[-1.4, -1.4], [1.4, 1.4]]
  env: {}                        # env overrides for the sweep only (over `env` above)
quick:
  env: {dt: 0.001, horizon: 0.3}
  sweep: {runs: 1, env: {horizon: 0.1}}
