# The author-code profile without the vehicle-4 cost artifact (docs/intersection.md §Tables): identical to
# configs/intersection-author.yaml except qp_zero_target_vehicles: [] (every vehicle's QP target its nominal a).
#   safe-envs reproduce intersection-author --config configs/intersection-author-no-v4.yaml --out results/intersection-author-no-v4
#   (`reproduce intersection --config` refuses it: it has no `study:` key, like intersection-author.yaml)
seed: 0
trials: 1000
scenarios: [straight, left_turn]
controllers: [e-cbf, ff-cbf, rff-cbf]   # e-cbf: the 0-CBF (exponential CBF on h0), which takes the slacked speed rows
# the Ailon FxTS kinematic-bicycle tracker on the time-scheduled waypoint reference (a1 = a2 = 0.4,
# a3 = a4 = 0.8, k1 = k2 = 2; box crossing first_T = 0.1 s; nominal saturated at 4π and 9.81)
agent: {name: ailon-fxts, first_T: 0.1}
env:
  omega_max: 12.566370614359172     # 4π: the author's ω bound (the thesis's π/2 would clip the tracker)
  accel_max: 1000.0                 # QP bound on a (input_bounds = false); the nominal keeps 9.81
  reject_predicted_collisions: false  # no Assumption-2.1 test: see redraw_on_first_qp_failure
  speed_constraint: linear          # v_max − v and v (not the product (2.9))
  terminate_on_deadlock: false      # no 3 s stop test: a stopped trial runs on to the 20 s horizon
filters:                            # speed-limit slack s ∈ [0, 1]: cost Σ(a − a⁰)²/9.81² + Σs², i.e. weight 9.81² relative to a
  e-cbf: {speed_slack: {max: 1.0, weight: 96.2361}}
  ff-cbf: {alpha_mode: h0_scaled, speed_slack: {max: 1.0, weight: 96.2361}}   # α(H) = h0·H
  rff-cbf: {relaxation: {saturated_rate: kept}, speed_slack: {max: 1.0, weight: 96.2361}}   # τ̇ term kept where the max saturates
stop_on_infeasible: true            # a trial ends on a QP not solved to optimality
deadlock_rule: timeout              # deadlock = the 20 s horizon reached without success
redraw_on_first_qp_failure: true    # redraw the IC only when the first QP fails
qp_zero_target_vehicles: []         # without uCost(4) = 0
non_communicating_vehicles: []      # [3]: the committed nNon = 1 (the README says all communicate; an ablation row)
quick:
  trials: 3
