# Thesis §6.4.2.1 warehouse goal-seeking: the nominal scene (Figs 6.9–6.13) and a Monte Carlo over
# randomized robot starts and traffic timings (beyond the thesis). Scene numbers (9 bicycles,
# l_r = l_f = 1, ω̄ = π/4, ā = 0.25g, Δt = 0.05, t_f = 40 s, starts, goals, traffic, s_M = 1, corridor,
# ε = 1e-3, 2R = 1, τ̄ = 2, randomization ranges) are WarehouseEnv.default_config() in
# safe_envs/scenarios/warehouse.py; the filter's gains are its filter_facts["consolidated"].
study: warehouse
seed: 0
trials: 20                 # Monte Carlo scenes (N), besides the one nominal scene
filter: c-cbf           # each robot's decentralized C-CBF-QP (6.46), QP weight law (6.25)
env: {}                    # overrides of WarehouseEnv.default_config() (e.g. {nonresponsive_law: code})
# every scene runs under each variant (env and filter-option overrides); the figures use the first
variants:
  - {label: worst case, filter_options: {worst_case_others: true}}   # non-communicating (§6.4.2.1)
  - {label: zero, filter_options: {worst_case_others: false}}        # others' inputs predicted zero
  - {label: worst case + slip, env: {slip_limit: 1.0471975511965976}, filter_options: {worst_case_others: true}}  # + h_β, B = π/3 (§6.4.1.2)
quick:
  trials: 1
  env: {horizon: 3.0}
