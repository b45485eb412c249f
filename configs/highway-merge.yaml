# Thesis §5.3.2 (Tables 5.3–5.5, Figs 5.3–5.5): highway on-ramp merge among IDM traffic, cascaded RA-CBF.
# Scenario numbers (road, traffic, ego (5.24), noise, barriers, Table 5.5's ρ_d) are
# HighwayMergeEnv.default_config(): safe_envs/scenarios/highway_merge.py. This file says what the study runs.
study: highway-merge
seed: 0
trials: 1000                         # per configuration (§5.3.2)
eta_config: highway-merge-eta.yaml   # η_i (Table 5.3), written by `python -m safe_envs.app.studies.highway_eta`
traffic: batched                     # "batched" (tested equal to highway-env's IDM) | "highway-env"
env: {}                              # overrides of HighwayMergeEnv.default_config() for every configuration
configurations:
  - name: "rho<=0.01"                # Table 5.5: road 1 − Πρ_d = 0.99999, collisions (1 − Πρ_d)^10 = 0.991
    env: {}
  - name: "rho<=0.12"                # ours: first collision level raised so that (1 − Πρ_d)^10 ≈ 0.88 (docs §Configurations)
    env: {risk: {collision: {rho_d: [0.667, 0.15, 0.4, 0.5, 0.6]}}}
record_every: 4                      # steps between stored trajectory / input samples
highlight_trial: 0                   # Figs 5.3 and 5.4
snapshot_times: [0.0, 2.0, 4.0]      # Fig 5.3
quick:
  trials: 3
