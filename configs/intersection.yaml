# Thesis §2.3.1 centralized intersection study: Tables 2.1 (all straight) and 2.2 (one left turn),
# Figs 2.3–2.4. Scene numbers (dynamics, lanes, 2R, ω̄, ā, initial-condition randomization
# d0 = 12, Δd = 5, s0 = 6, Δs = 3, Assumption 2.1 rejection with τ̄ = 5 s) are
# IntersectionEnv.default_config() in safe_envs/scenarios/intersection.py; filter numbers
# (τ̄ = 5, k = 1000, ε = 1e-3, α = 10h, k0 = 0.1·max(τ̂ − 1, 1e-3), l0 = 10, l1 = √60) are the
# filters' defaults (wrappers/builders/collision.py, the env's config["filters"]["cbf"]).
# This is the thesis-text profile; configs/intersection-author.yaml is the author-code profile
# (docs/intersection.md §Author-code profile), every key below that differs is one of its settings.
study: intersection
seed: 0
trials: 1000                        # N per row (§2.3.1)
scenarios: [straight, left_turn]    # Table 2.1, Table 2.2
controllers: [cbf, ff-cbf, rff-cbf] # 0-CBF (2.13, exponential form), FF-CBF (2.17), RFF-CBF (2.23)
agent: null                         # nominal: null = the scenario's (Appendix-A LQR with curvature feed-forward)
env: {}                             # overrides of IntersectionEnv.default_config()
filters: {}                         # per-controller option overrides, e.g. {rff-cbf: {tau_bar: 4.0}}
# "Feas." counts trials whose QP was always feasible; false (thesis): an infeasible step applies the
# filter's fallback and the trial goes on; true: the trial ends at its first failed QP (author's code).
stop_on_infeasible: false
# Initial conditions: the env rejects draws violating Assumption 2.1 (env reject_predicted_collisions);
# true: instead redraw while the first step's QP fails (the author's rule).
redraw_on_first_qp_failure: false
# The author's per-vehicle QP targets (safe_envs/app/studies/intersection_qp_roles.py), vehicle indices from 0:
qp_zero_target_vehicles: []         # [3]: uCost(4) = 0, vehicle 4's a pulled toward 0 in the shared QP
non_communicating_vehicles: []      # [3]: nNon = 1, vehicle 4 solves its own QP
# "stopped": all vehicles stopped for 3 s (§2.3.1, thesis); "timeout": a trial that reaches the
# 20 s horizon without success (the author's simulate_monte_carlo.m, docs/sources.md §11 #10).
deadlock_rule: stopped
quick:
  trials: 3
