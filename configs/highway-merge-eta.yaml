# η_i of the highway merge (thesis §5.3.2, Table 5.3) — written by
#   python -m safe_envs.app.studies.highway_eta --trials 200 --seed 0 --traffic batched
# max ‖L_σB‖ over S_μi = {B < μ_i}, μ_i = i/5, over all nominal trials and times; gamma = max B(z0) (Table 5.4's μ_0).
# `env` is an env config for HighwayMerge-v0 (configs/highway-merge.yaml loads it); docs/highway_merge.md §η.
env:
  risk:
    road:
      eta:
      - 0.0053991
      - 0.0118668
      - 0.0194641
      - 0.0261118
      - 0.0342093
    collision:
      eta:
      - 0.00445509
      - 0.00742285
      - 0.0100507
      - 0.0124424
      - 0.0148712
gamma:
  road: 0.0698089
  collision: 1.85931e-06
