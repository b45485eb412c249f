# Table 5.2 with I_L's second-order Euler term (docs/stochastic.md §I_L): the RA-CBF rows of configs/stochastic-robot.yaml
# with ra-cbf second_order_integral: true.
#   safe-envs reproduce stochastic-robot --config configs/stochastic-robot-second-order.yaml --out results/stochastic-robot-second-order
study: stochastic-robot
seed: 0
trials: 100000                   # N per row (Tables 5.1 and 5.2)
chunk: 10000                     # trials per stored record: the unit a killed run resumes from and --workers splits
nominal_gain: 2.0                # u0 = −k(z − s_g), k = 2
gamma: 0.5                       # γ = B(z0) (5.5)
scbf_cases: table                # (5.7) case conditions: "table" (Table 5.1, Remark 5.1) | "printed"
scbf_rows: []
racbf_rows:                      # Table 5.2: the specified risk ρ_d; alpha: the gain of α(h) = αh in (5.12), unpublished:
  - {rho_d: 0.010, alpha: 10.0}  #   10 from the author's Monte Carlo output name (docs/stochastic.md §Class-K gain)
  - {rho_d: 0.505, alpha: 10.0}
env: {}                          # overrides of StochasticRobotEnv.default_config(), e.g. {noise_convention: per_step}
filters:                         # options for every row of that filter (see docs/stochastic.md)
  s-cbf: {}
  ra-cbf: {second_order_integral: true}
figure_rows: {s-cbf: 0, ra-cbf: 0}   # Fig 5.2: S-CBF at ρ_S-CBF ≤ 0.505 vs RA-CBF at ρ ≤ 0.01
figure_paths: 25                 # sample paths per filter drawn on Fig 5.1
quick:
  trials: 2000
  chunk: 1000
  figure_paths: 5
