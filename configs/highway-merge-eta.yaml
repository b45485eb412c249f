# η_i of the highway merge (thesis §5.3.2, Table 5.3) — written by
#   python -m safe_envs.app.studies.highway_eta --trials 4 --seed 0 --traffic batched
# max ‖L_σB‖ over S_μi = {B < μ_i}, μ_i = i/5, over all nominal trials and times; gamma = max B(z0) (Table 5.4's μ_0).
# `env` is an env config for HighwayMerge-v0 (configs/highway-merge.yaml loads it); docs/highway_merge.md §η.
env:
  risk:
    road:
      eta:
      - 0.00474179
      - 0.0115668
      - 0.0186204
      - 0.0244965
      - 0.0244965
    collision:
      eta:
      - 0.00383369
      - 0.00692256
      - 0.00937494
      - 0.0119455
      - 0.0146242
gamma:
  road: 0.0690642
  collision: 1.37797e-06
