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
    from safe_envs.studies.base import STUDIES
    from wrappers.estimators import describe_estimators
    from wrappers.registry import describe_filters

    print("Environments (gymnasium.make):")
    for env_id in safe_envs.env_ids():
        print(f"  {env_id}")
    if safe_envs.parallel_env_ids():
        print("Multi-agent environments (pettingzoo.make('parallel', ...)):")
        for env_id in safe_envs.parallel_env_ids():
            print(f"  {env_id}")
    for title, table in (("Filters", describe_filters()), ("Estimators", describe_estimators()), ("Agents", describe_agents())):
        print(f"{title}:")
        width = max((len(k) for k in table), default=0)
        for name, desc in table.items():
            print(f"  {name.ljust(width)}  {desc}")
    print("Studies (safe-envs reproduce):")
    for name in STUDIES:
        print(f"  {name}")
    return 0


def _cmd_run(args) -> int:
    import gymnasium as gym
    from tqdm.auto import tqdm

    import safe_envs  # noqa: F401  (registers the ids)
    from agents.registry import make_agent
    from safe_envs.plotting import save_run_figure
    from safe_envs.rollout import run_episode
    from wrappers.registry import make_filter

    kwargs = {"config": args.config} if args.config else {}
    env = gym.make(args.env_id, render_mode="rgb_array", **kwargs)
    env = make_filter(env, args.filter)
    policy = make_agent(args.agent, env)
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
    print(f"{args.env_id}  filter={args.filter}  agent={summary['agent']}  episodes={args.episodes}")
    for s in summaries:
        print(
            f"  episode {s['episode']}: steps={s['steps']} return={s['return']:.3f} cost={s['cost_sum']:.0f} "
            f"min h={s['min_constraint']:.4g} interventions={s['interventions']} infeasible={s['infeasible_steps']}"
        )
    print(f"wrote {out / 'summary.json'} and {fig}")
    env.close()
    return 0


def _cmd_reproduce(args) -> int:
    from safe_envs.studies.base import reproduce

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

    run = sub.add_parser("run", help="run episodes of an env with a filter and a nominal agent")
    run.add_argument("env_id")
    run.add_argument("--filter", default="none")
    run.add_argument("--agent", default=None, help="nominal agent (default: the scenario's)")
    run.add_argument("--episodes", type=int, default=1)
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--config", default=None, help="YAML file overriding the env's default_config()")
    run.add_argument("--out", default="runs")
    run.set_defaults(fn=_cmd_run)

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
    from safe_envs.errors import SafeEnvsError

    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except SafeEnvsError as exc:
        print(f"safe-envs: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
