# Thesis §4.4.2: Koopman-based FxT identification on the double-integrator lemniscate (Figs 4.1–4.4).
# Scenario numbers are DoubleIntegratorLemniscateEnv.default_config()
# (safe_envs/scenarios/double_integrator.py); estimator gains are KoopmanGeneratorEstimator's
# defaults (wrappers/estimators/koopman.py). This file says what the study runs.
study: koopman
seed: 0
# filter name and whether the estimator reads the noisy sensor; the thesis ran noise for the
# robust and robust-adaptive controllers
runs:
  - {controller: none, noise: false}
  - {controller: dd-km, noise: false}
  - {controller: dd-kg, noise: false}
  - {controller: koopman-naive, noise: false}
  - {controller: koopman-robust, noise: false}
  - {controller: koopman-robust-adaptive, noise: false}
  - {controller: koopman-robust, noise: true}
  - {controller: koopman-robust-adaptive, noise: true}
# Gaussian measurement noise on x and ẋ (the thesis gives no level; docs/koopman.md §Parameters)
noise: {state_std: 0.001, rate_std: 0.01}
env: {}                # overrides of the env's default_config()
# per-controller option overrides, e.g. {koopman-robust: {estimator_options: {basis: monomial}}}.
# The DD baselines refit every 10 steps (10 ms) instead of every step, to keep the study within
# its time budget (a 500-sample least squares and a 16×16 matrix logarithm per fit)
filters:
  dd-km: {estimator_options: {refit_every: 10}}
  dd-kg: {estimator_options: {refit_every: 10}}
settle_tolerance: 0.5  # ‖d − d̂‖∞ [m/s²] (5 % of C) below which d̂ counts as settled
quick:
  env: {horizon: 0.05}
  runs:
    - {controller: none, noise: false}
    - {controller: dd-kg, noise: false}
    - {controller: koopman-robust, noise: false}
    - {controller: koopman-robust-adaptive, noise: true}
