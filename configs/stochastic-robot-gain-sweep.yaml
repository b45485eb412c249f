# The class-K gain sweep of docs/stochastic.md §Class-K gain: both Table 5.2 rows at α(h) = αh, α ∈ {1, 3, 10, 30}.
# safe-envs reproduce stochastic-robot --config configs/stochastic-robot-gain-sweep.yaml --out results/stochastic-robot-gain-sweep
study: stochastic-robot
seed: 0
trials: 100000                   # N per row (Tables 5.1 and 5.2)
chunk: 10000                     # trials per stored record: the unit a killed run resumes from and --workers splits
nominal_gain: 2.0                # u0 = −k(z − s_g), k = 2
gamma: 0.5                       # γ = B(z0) (5.5)
scbf_cases: table                # (5.7) case conditions: "table" (Table 5.1, Remark 5.1) | "printed"
scbf_rows: []
racbf_rows:
  - {rho_d: 0.010, alpha: 1.0}
  - {rho_d: 0.010, alpha: 3.0}
  - {rho_d: 0.010, alpha: 10.0}
  - {rho_d: 0.010, alpha: 30.0}
  - {rho_d: 0.505, alpha: 1.0}
  - {rho_d: 0.505, alpha: 3.0}
  - {rho_d: 0.505, alpha: 10.0}
  - {rho_d: 0.505, alpha: 30.0}
env: {}                          # overrides of StochasticRobotEnv.default_config(), e.g. {noise_convention: per_step}
filters:                         # options for every row of that filter (see docs/stochastic.md)
  s-cbf: {}
  ra-cbf: {}
figure_rows: {s-cbf: 0, ra-cbf: 2}   # Fig 5.2: RA-CBF at ρ_d = 0.01, α = 10
figure_paths: 25                 # sample paths per filter drawn on Fig 5.1
quick:
  trials: 2000
  chunk: 1000
  figure_paths: 5
