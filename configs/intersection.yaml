# Thesis §2.3.1 centralized intersection study: Tables 2.1 (all straight) and 2.2 (one left turn),
# Figs 2.3–2.4. Scene numbers (dynamics, lanes, 2R, ω̄, ā, initial-condition randomization
# d0 = 12, Δd = 5, s0 = 6, Δs = 3, Assumption 2.1 rejection with τ̄ = 5 s) are
# IntersectionEnv.default_config() in safe_envs/scenarios/intersection.py; filter numbers
# (τ̄ = 5, k = 1000, ε = 1e-3, α = 10h, k0 = 0.1·max(τ̂ − 1, 1e-3), l0 = 10, l1 = √60) are the
# filters' defaults (wrappers/builders_intersection.py, the env's config["filters"]["cbf"]).
study: intersection
seed: 0
trials: 1000                        # N per row (§2.3.1)
scenarios: [straight, left_turn]    # Table 2.1, Table 2.2
controllers: [cbf, ff-cbf, rff-cbf] # 0-CBF (2.13, exponential form), FF-CBF (2.17), RFF-CBF (2.23)
env: {}                             # overrides of IntersectionEnv.default_config()
filters: {}                         # per-controller option overrides, e.g. {rff-cbf: {tau_bar: 4.0}}
# The author's code ended a trial at its first failed QP (SCENARIOS.md §2.2); "Feas." counts trials
# whose QP was always feasible. false: keep going with the filter's fallback.
stop_on_infeasible: true
# "stopped": all vehicles stopped for 3 s (§2.3.1, thesis); "timeout": a trial that reaches the
# 20 s horizon without success (the author's simulate_monte_carlo.m, SCENARIOS.md §11 #10).
deadlock_rule: stopped
quick:
  trials: 3
