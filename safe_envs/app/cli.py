"""The ``safe-envs`` command line: ``list``, ``run`` and ``reproduce`` (ARCHITECTURE.md contract)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _cmd_list(args) -> int:
    import safe_envs
    from agents.registry import describe_agents
    from safe_envs.app.studies.base import STUDIES
    from wrappers.registry import describe_estimators, describe_filters

    print("Environments (gymnasium.make):")
    for env_id in safe_envs.env_ids():
        print(f"  {env_id}")
    if safe_envs.parallel_env_ids():
        print("Multi-agent environments (pettingzoo.make('parallel', ...)):")
        for env_id in safe_envs.parallel_env_ids():
            print(f"  {env_id}")
    tables = (("Filters", describe_filters()), ("Estimators", describe_estimators()), ("Agents", describe_agents()), ("Studies (safe-envs reproduce)", STUDIES.describe()))
    for title, table in tables:
        print(f"{title}:")
        width = max((len(k) for k in table), default=0)
        for name, desc in table.items():
            print(f"  {name.ljust(width)}  {desc}")
    return 0


def _cmd_run(args) -> int:
    import gymnasium as gym
    from tqdm.auto import tqdm

    import safe_envs  # noqa: F401  (registers the ids)
    from agents.registry import make_agent
    from safe_envs.errors import ConfigError
    from safe_envs.app.plotting import save_run_figure
    from safe_envs.app.rollout import run_episode
    from wrappers.registry import make_filter

    kwargs = {"config": args.config} if args.config else {}
    agent_options = {}
    if args.model:
        if args.agent != "sb3":
            raise ConfigError("--model is the path of a trained SB3 model: use it with --agent sb3")
        model = Path(args.model)
        trained = model.with_name("training.json")
        setup = json.loads(trained.read_text()) if trained.exists() else {}
        # the agent acts in the normalized action space it was trained in
        kwargs.update({"normalize_actions": True, **setup.get("env_kwargs", {})})
        agent_options = {"path": model, "algorithm": setup.get("algorithm", args.algo)}
    env = gym.make(args.env_id, render_mode="rgb_array", **kwargs)
    env = make_filter(env, args.filter)
    policy = make_agent(args.agent, env, **agent_options)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    episodes, summaries = [], []
    for k in tqdm(range(args.episodes), desc=f"{args.env_id} [{args.filter}]", unit="episode"):
        ep = run_episode(env, policy, seed=args.seed + k)
        episodes.append(ep)
        summaries.append({"episode": k, "seed": args.seed + k, **ep.summary()})
    summary = {
        "env_id": args.env_id,
        "filter": args.filter,
        "agent": type(policy).__name__,
        "episodes": summaries,
        "mean_return": float(np.mean([s["return"] for s in summaries])),
        "unsafe_episodes": int(sum(s["min_constraint"] < 0 for s in summaries)),
        "total_infeasible_steps": int(sum(s["infeasible_steps"] for s in summaries)),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    fig = save_run_figure(env, episodes[-1], out / "trajectory.png", title=f"{args.env_id} — filter {args.filter}")
    if args.gif:
        from safe_envs.app.video import record_episode

        gif = record_episode(env, policy, out / "episode.gif", seed=args.seed)
        print(f"wrote {gif} (episode with seed {args.seed})")
    print(f"{args.env_id}  filter={args.filter}  agent={summary['agent']}  episodes={args.episodes}")
    for s in summaries:
        print(
            f"  episode {s['episode']}: steps={s['steps']} return={s['return']:.3f} cost={s['cost_sum']:.0f} "
            f"min h={s['min_constraint']:.4g} interventions={s['interventions']} infeasible={s['infeasible_steps']}"
        )
    print(f"wrote {out / 'summary.json'} and {fig}")
    env.close()
    return 0


def _cmd_config(args) -> int:
    import gymnasium as gym
    import yaml

    import safe_envs  # noqa: F401  (registers the ids)

    env = gym.make(args.env_id, disable_env_checker=True).unwrapped
    header = f"# {args.env_id}: {type(env).__name__}.default_config() (override any key with --config FILE)\n"
    print(header + yaml.safe_dump(type(env).default_config(), sort_keys=False), end="")
    return 0


def _cmd_train(args) -> int:
    import safe_envs  # noqa: F401  (registers the ids)
    from agents.sb3 import train

    from safe_envs.config import load_yaml

    # the overrides themselves (not the file's path) go into training.json, so `run --model` can rebuild the env
    env_kwargs = load_yaml(args.config) if args.config else {}
    path = train(args.env_id, args.filter, args.algo, args.timesteps, args.seed, args.out, env_kwargs=env_kwargs)
    print(f"trained {args.algo} on {args.env_id} behind filter '{args.filter}' for {args.timesteps} steps")
    print(f"wrote {path}, {Path(args.out) / 'monitor.monitor.csv'}, {Path(args.out) / 'training.png'}")
    print(f"evaluate: safe-envs run {args.env_id} --filter {args.filter} --agent sb3 --model {path}")
    return 0


def _cmd_reproduce(args) -> int:
    from safe_envs.app.studies.base import reproduce

    result = reproduce(
        args.study,
        out_dir=args.out,
        trials=args.trials,
        seed=args.seed,
        workers=args.workers,
        quick=args.quick,
        config_path=args.config,
    )
    print(result.table)
    out = Path(args.out) if args.out else Path("results") / args.study
    print(f"wrote {out / 'results.json'}" + "".join(f", {p}" for p in result.figures))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="safe-envs", description="Safe-control environments and CBF safety filters.")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="list env ids, filters, estimators, agents and studies").set_defaults(fn=_cmd_list)


    cfg = sub.add_parser("config", help="print an env's default configuration as YAML (a starting point for --config)")
    cfg.add_argument("env_id")
    cfg.set_defaults(fn=_cmd_config)

    run = sub.add_parser("run", help="run episodes of an env with a filter and a nominal agent")
    run.add_argument("env_id")
    run.add_argument("--filter", default="none")
    run.add_argument("--agent", default=None, help="nominal agent (default: the scenario's)")
    run.add_argument("--episodes", type=int, default=1)
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--config", default=None, help="YAML file overriding the env's default_config()")
    run.add_argument("--out", default="runs")
    run.add_argument("--gif", action="store_true", help="also write the first episode as an animated GIF")
    run.add_argument("--model", default=None, help="trained SB3 model (.zip) for --agent sb3")
    run.add_argument("--algo", default="PPO", help="SB3 algorithm of --model when no training.json is beside it")
    run.set_defaults(fn=_cmd_run)

    train = sub.add_parser("train", help="train a Stable-Baselines3 agent behind a safety filter (the 'rl' extra)")
    train.add_argument("env_id")
    train.add_argument("--filter", default="none")
    train.add_argument("--algo", default="PPO", help="PPO | SAC | TD3 | A2C | DDPG")
    train.add_argument("--timesteps", type=int, default=10_000)
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--config", default=None, help="YAML file overriding the env's default_config()")
    train.add_argument("--out", default="runs/train")
    train.set_defaults(fn=_cmd_train)

    rep = sub.add_parser("reproduce", help="reproduce a thesis study")
    rep.add_argument("study")
    rep.add_argument("--trials", type=int, default=None)
    rep.add_argument("--seed", type=int, default=None)
    rep.add_argument("--workers", type=int, default=1)
    rep.add_argument("--out", default=None)
    rep.add_argument("--quick", action="store_true", help="a small run for smoke tests")
    rep.add_argument("--config", default=None, help="study YAML (default: configs/STUDY.yaml)")
    rep.set_defaults(fn=_cmd_reproduce)
    return parser


def main(argv: list[str] | None = None) -> int:
    from gymnasium.error import Error as GymnasiumError

    from safe_envs.errors import SafeEnvsError

    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except (SafeEnvsError, GymnasiumError) as exc:  # bad names, configs, actions: a message, not a traceback
        print(f"safe-envs: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
