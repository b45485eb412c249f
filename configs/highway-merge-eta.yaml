# η_i of the highway merge (thesis §5.3.2, Table 5.3) — written by
#   python -m safe_envs.app.studies.highway_eta --trials 1000 --seed 0 --traffic batched
# max ‖L_σB‖ over S_μi = {B < μ_i}, μ_i = i/5, over all nominal trials and times; gamma = max B(z0) (Table 5.4's μ_0).
# `env` is an env config for HighwayMerge-v0: its defaults read it (measured_eta) and configs/highway-merge.yaml
# names it (eta_config); the one home of the measured η (docs/highway_merge.md §η).
env:
  risk:
    road:
      eta:
      - 0.0054367
      - 0.0119706
      - 0.0195291
      - 0.0261461
      - 0.0342949
    collision:
      eta:
      - 0.00445509
      - 0.00748342
      - 0.0100706
      - 0.0124974
      - 0.0148763
gamma:
  road: 0.0698625
  collision: 1.88659e-06
