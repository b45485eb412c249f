# docs/intersection.md §Ablation: the intersection study from the thesis-text profile (configs/intersection.yaml,
# or base_config), with one setting of the author-code profile switched on per row
# (safe_envs/app/studies/intersection_ablation.py lists each setting's overrides).
study: intersection-ablation
seed: 0
trials: 1000                        # N per row
scenarios: [straight, left_turn]
base_config: null                   # null: configs/intersection.yaml
settings: [baseline, ff_alpha_h0, rff_kept_rate, qp_accel_bound, end_on_qp_failure, ic_redraw,
           speed_slack, deadlock_timeout, vehicle4_cost, vehicle4_non_communicating, nominal]
quick:
  trials: 1
  scenarios: [straight]
  settings: [baseline, vehicle4_cost]
