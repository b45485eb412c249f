"""The empirical η_i of the highway merge (thesis §5.3.2, Table 5.3), written to the env config.

    python -m safe_envs.app.studies.highway_eta [--trials 1000] [--seed 0] [--workers 2] [--out configs/highway-merge-eta.yaml]

As §5.3.2 describes: simulate N trials (default 1000) and take, for every barrier B = e^{−h} and
sub-level set S_{μ_i} = {B < μ_i}, η_i = max ‖L_σB(z)‖ = max ‖e^{−h}·∂h/∂z·σ‖ over all visited states
in S_{μ_i}, all trials and all times — one row for the road barrier and one for the 10 collision
barriers together. The trials run the scenario's nominal (the merge LQR, unfiltered: η is a
property of the model and the visited states, needed before the RA-CBF can be built), with the
study's traffic backend. γ = max B(z₀) over the trials is written too (Table 5.4 uses it as μ_0).
The output YAML holds ``env`` — an env config (``risk.road.eta``, ``risk.collision.eta``) that
``HighwayMergeEnv.default_config()`` reads and ``configs/highway-merge.yaml`` names — and ``gamma``;
the command prints Tables 5.3 and 5.4.
"""

from __future__ import annotations

import argparse
import functools
from pathlib import Path

import numpy as np
import yaml

from safe_envs.app.studies.base import TrialStore, config_fingerprint, run_trials
from safe_envs.app.studies.highway_merge import make_env, trial_seeds
from safe_envs.config import configs_dir

LEVELS = (0.2, 0.4, 0.6, 0.8, 1.0)


def noise_gains(spec, t: float, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B_i, ‖L_σB_i‖) of every barrier B_i = e^{−h_i} at (t, z): L_σB = −e^{−h}·∂h/∂z·σ."""
    h = np.array([float(c.value(t, z)) for c in spec.constraints])
    grad = np.stack([c.grad(t, z) for c in spec.constraints])
    B = np.exp(-h)
    sigma = spec.model.diffusion(z)
    return B, np.linalg.norm((B[:, None] * grad) @ sigma, axis=-1)


def eta_trial(key: dict, traffic: str, env_cfg: dict) -> dict:
    """Per-level maxima of ‖L_σB‖ (road; collisions over all vehicles) over one nominal trial, and B(z₀)."""
    env, policy = make_env(env_cfg, traffic, None)
    env.reset(seed=key["seed"])
    spec = env.safety_spec
    best = {"road": np.zeros(len(LEVELS)), "collision": np.zeros(len(LEVELS))}
    B0, _ = noise_gains(spec, env.t, env.state)
    while True:
        B, gain = noise_gains(spec, env.t, env.state)
        for kind, sl in (("road", slice(0, 1)), ("collision", slice(1, None))):
            for i, mu in enumerate(LEVELS):
                inside = B[sl] < mu
                if np.any(inside):
                    best[kind][i] = max(best[kind][i], float(np.max(gain[sl][inside])))
        _, _, term, trunc, _ = env.step(policy.act(env.state, env.t))
        if term or trunc:
            break
    return {"road": best["road"].tolist(), "collision": best["collision"].tolist(), "gamma_road": float(B0[0]), "gamma_collision": float(np.max(B0[1:]))}


def measure(trials: int, seed: int, workers: int, traffic: str, store_path: Path, env_cfg: dict | None = None) -> dict:
    """η per kind and level, and γ per kind, over ``trials`` nominal trials."""
    keys = [{"trial": i, "seed": s} for i, s in enumerate(trial_seeds(seed, trials))]
    store = TrialStore(store_path, config_fingerprint({"traffic": traffic, "env": env_cfg or {}}, seed))
    records = run_trials(keys, functools.partial(eta_trial, traffic=traffic, env_cfg=env_cfg or {}), store, workers=workers, desc="η trials")
    eta = {kind: np.max([r[kind] for r in records], axis=0).tolist() for kind in ("road", "collision")}
    gamma = {kind: float(max(r[f"gamma_{kind}"] for r in records)) for kind in ("road", "collision")}
    return {"eta": eta, "gamma": gamma}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--traffic", default="batched")
    parser.add_argument("--out", type=Path, default=configs_dir() / "highway-merge-eta.yaml")
    parser.add_argument("--records", type=Path, default=Path("results") / "highway-merge-eta" / "trials.jsonl")
    args = parser.parse_args(argv)
    result = measure(args.trials, args.seed, args.workers, args.traffic, args.records)
    config = {
        "env": {"risk": {kind: {"eta": [float(f"{v:.6g}") for v in result["eta"][kind]]} for kind in ("road", "collision")}},
        "gamma": {kind: float(f"{v:.6g}") for kind, v in result["gamma"].items()},
    }
    header = (
        "# η_i of the highway merge (thesis §5.3.2, Table 5.3) — written by\n"
        f"#   python -m safe_envs.app.studies.highway_eta --trials {args.trials} --seed {args.seed} --traffic {args.traffic}\n"
        "# max ‖L_σB‖ over S_μi = {B < μ_i}, μ_i = i/5, over all nominal trials and times; gamma = max B(z0) (Table 5.4's μ_0).\n"
        "# `env` is an env config for HighwayMerge-v0: its defaults read it (measured_eta) and configs/highway-merge.yaml\n"
        "# names it (eta_config); the one home of the measured η (docs/highway_merge.md §η).\n"
    )
    args.out.write_text(header + yaml.safe_dump(config, sort_keys=False))
    from wrappers.cbf.stochastic import level_risk_bounds

    print(f"wrote {args.out}")
    for kind in ("road", "collision"):
        rho = level_risk_bounds([result["gamma"][kind], *LEVELS], result["eta"][kind], 4.0)
        print(f"{kind:<10} η_i = {np.round(result['eta'][kind], 6).tolist()}   ρ_i (5.23) = {np.round(rho, 6).tolist()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
