# One row of Table 5.2 (thesis §5.3.1): the RA-CBF (5.12)–(5.13) at the specified risk ρ_d = 0.010, the other
# rows of configs/stochastic-robot.yaml left out (an empty scbf_rows runs no Table 5.1 row). Its trials are those
# of that row in the default study (the same keys and seeds). Used for the 10⁶-trial Dask run (docs/scale.md):
#   safe-envs reproduce stochastic-robot --config configs/stochastic-robot-racbf-row1.yaml --trials 1000000 \
#       --backend dask --scheduler tcp://127.0.0.1:8786 --out results/stochastic-robot-racbf-1e6
study: stochastic-robot
seed: 0
trials: 100000                   # N per row (Tables 5.1 and 5.2)
chunk: 10000                     # trials per stored record: the unit a killed run resumes from and a Dask task
nominal_gain: 2.0                # u0 = −k(z − s_g), k = 2
gamma: 0.5                       # γ = B(z0) (5.5)
scbf_cases: table                # (5.7) case conditions: "table" (Table 5.1, Remark 5.1) | "printed"
scbf_rows: []
racbf_rows:                      # Table 5.2 row 1; alpha: the gain of α(h) = αh in (5.12), unpublished:
  - {rho_d: 0.010, alpha: 10.0}  #   10 from the author's Monte Carlo output name (docs/stochastic.md §Class-K gain)
env: {}                          # overrides of StochasticRobotEnv.default_config()
filters:                         # options for every row of that filter (see docs/stochastic.md)
  s-cbf: {}
  ra-cbf: {}
figure_rows: {s-cbf: 0, ra-cbf: 0}   # Fig 5.2: the RA-CBF row (no S-CBF row here)
figure_paths: 25                 # sample paths per filter drawn on Fig 5.1
quick:
  trials: 2000
  chunk: 1000
  figure_paths: 5
