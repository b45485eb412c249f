# Thesis §4.4.2: Koopman-based FxT identification on the double-integrator lemniscate (Figs 4.1–4.4).
# Scenario numbers are DoubleIntegratorLemniscateEnv.default_config()
# (safe_envs/scenarios/double_integrator.py); estimator gains are KoopmanGeneratorEstimator's
# defaults (wrappers/estimators/koopman.py). This file says what the study runs.
study: koopman
seed: 0
# filter name, variant (default `thesis`: the filter's defaults, i.e. the thesis's sinusoid basis and
# ξ(t) as printed; other names are keys of `variants` below) and whether the estimator reads the
# noisy sensor. The thesis ran noise for the robust and robust-adaptive controllers.
runs:
  - {controller: none, noise: false}
  - {controller: dd-km, noise: false}
  - {controller: dd-kg, noise: false}
  - {controller: koopman-naive, noise: false}
  - {controller: koopman-robust, noise: false}
  - {controller: koopman-robust-adaptive, noise: false}
  - {controller: koopman-robust, noise: true}
  - {controller: koopman-robust-adaptive, noise: true}
  # ξ(t) with the gain k_V that (4.44)–(4.47) drop (docs/koopman.md §Differences)
  - {controller: koopman-robust, variant: corollary-3.2, noise: false}
  - {controller: koopman-robust-adaptive, variant: corollary-3.2, noise: false}
  # the author's code: monomials [z, z², 1] of z = x/100 instead of the thesis's sinusoids
  - {controller: dd-km, variant: monomial, noise: false}
  - {controller: dd-kg, variant: monomial, noise: false}
  - {controller: koopman-naive, variant: monomial, noise: false}
  - {controller: koopman-robust, variant: monomial, noise: false}
  - {controller: koopman-robust-adaptive, variant: monomial, noise: false}
# named option overrides, merged over `filters` for the runs that name them (no '_' in names)
variants:
  corollary-3.2: {estimator_options: {bound_form: corollary-3.2}}
  monomial: {estimator_options: {basis: monomial, basis_options: {scale: 100.0}}}  # docs/sources.md §5
# Gaussian measurement noise on x and ẋ (the thesis gives no level; docs/koopman.md §Parameters)
noise: {state_std: 0.001, rate_std: 0.01}
env: {}                # overrides of the env's default_config()
# per-controller option overrides, e.g. {koopman-robust: {alpha: 2.0}}.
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
    - {controller: koopman-robust, variant: monomial, noise: false}
