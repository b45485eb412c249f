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
    if args.episodes < 1:
        raise ConfigError(f"--episodes must be at least 1, got {args.episodes}")
    env = gym.make(args.env_id, render_mode="rgb_array", **kwargs)
    env = make_filter(env, args.filter)
    agent_name = args.agent if args.agent is not None else env.unwrapped.config.get("agent", {}).get("name", "zero")
    policy = make_agent(agent_name, env, **agent_options)
    out = Path(args.out) if args.out is not None else run_directory(Path("runs"), args.env_id, args.filter)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the output folder {out}: {exc}") from exc
    episodes, summaries = [], []
    for k in tqdm(range(args.episodes), desc=f"{args.env_id} [{args.filter}]", unit="episode"):
        ep = run_episode(env, policy, seed=args.seed + k)
        episodes.append(ep)
        summaries.append({"episode": k, "seed": args.seed + k, **ep.summary()})
    summary = {
        "env_id": args.env_id,
        "filter": args.filter,
        "agent": agent_name,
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
            + "".join(f" {k}={v}" for k, v in s["task"].items())
        )
    print(f"wrote {out / 'summary.json'} and {fig}")
    print(f"results in {out}/")
    env.close()
    return 0


def run_directory(root: Path, env_id: str, filter_name: str) -> Path:
    """A new folder ``root/<env>-<filter>-<UTC timestamp>[-k]/`` for one ``run`` (never an earlier run's)."""
    from datetime import datetime, timezone

    stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
    base = f"{env_id.split('/')[-1]}-{filter_name.replace('+', '_')}-{stamp}"
    path, k = root / base, 1
    while path.exists():
        path, k = root / f"{base}-{k}", k + 1
    return path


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
    from safe_envs.errors import ConfigError

    # the overrides themselves (not the file's path) go into training.json, so `run --model` can rebuild the env
    env_kwargs = load_yaml(args.config) if args.config else {}
    hyperparams = load_yaml(args.hyperparams) if args.hyperparams else {}
    if not isinstance(hyperparams, dict):
        raise ConfigError(f"--hyperparams {args.hyperparams} must hold a mapping of {args.algo} keyword arguments")
    run = train(args.env_id, args.filter, args.algo, args.timesteps, args.seed, args.out, env_kwargs=env_kwargs,
                algorithm_options=hyperparams, n_envs=args.n_envs, vec_env=args.vec_env)
    print(f"trained {args.algo} on {args.env_id} behind filter '{args.filter}' for {run.steps} steps "
          f"({args.n_envs} envs, {run.vec_env} vec env) in {run.seconds:.1f} s: {run.steps / run.seconds:.0f} steps/s, "
          f"{run.episodes} episodes finished")
    print("wrote " + ", ".join(str(p) for p in run.written))
    if run.figure is None:
        print(f"no episode finished in {args.timesteps} steps, so {run.monitor} holds no episode and no training.png was drawn: "
              "train longer or shorten the episodes (--config with a smaller horizon or larger dt)")
    print(f"evaluate: safe-envs run {args.env_id} --filter {args.filter} --agent sb3 --model {run.model}")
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
        backend=args.backend,
        scheduler=args.scheduler,
    )
    print(result.table)
    out = Path(args.out) if args.out else Path("results") / (f"{args.study}-quick" if args.quick else args.study)
    print(f"wrote {out / 'results.json'}" + "".join(f", {p}" for p in result.figures))
    return 0


class _DefaultsHelpFormatter(argparse.HelpFormatter):
    """Appends "(default: X)" to an option's help unless the help already states its default or
    the option is a flag or has no default value."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default is None or action.default is False or action.default == argparse.SUPPRESS or not action.option_strings:
            return text
        return f"{text} (default: {action.default})"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="safe-envs", description="Safe-control environments and CBF safety filters.")
    sub = parser.add_subparsers(dest="command", required=True)
    fmt = {"formatter_class": _DefaultsHelpFormatter}
    sub.add_parser("list", help="list env ids, filters, estimators, agents and studies", **fmt).set_defaults(fn=_cmd_list)

    cfg = sub.add_parser("config", help="print an env's default configuration as YAML (a starting point for --config)", **fmt)
    cfg.add_argument("env_id", help="a registered env id, e.g. safe_envs/ShootTheGap-v0 (see `safe-envs list`)")
    cfg.set_defaults(fn=_cmd_config)

    run = sub.add_parser("run", help="run episodes of an env with a filter and a nominal agent", **fmt)
    run.add_argument("env_id", help="a registered env id, e.g. safe_envs/ShootTheGap-v0 (see `safe-envs list`)")
    run.add_argument("--filter", default="none", help="safety filter name ('none': the nominal input, bounded; see `safe-envs list`)")
    run.add_argument("--agent", default=None, help="nominal agent name (default: the scenario's, config key agent.name)")
    run.add_argument("--episodes", type=int, default=1, help="number of episodes (seeds --seed, --seed + 1, ...)")
    run.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    run.add_argument("--config", default=None, help="YAML file overriding the env's default_config() (default: none, the thesis values)")
    run.add_argument("--out", default=None, help="output folder (default: a new runs/<env>-<filter>-<UTC time>/)")
    run.add_argument("--gif", action="store_true", help="also write the first episode as an animated GIF")
    run.add_argument("--model", default=None, help="trained SB3 model (.zip) for --agent sb3 (default: none)")
    run.add_argument("--algo", default="PPO", help="SB3 algorithm of --model when no training.json is beside it")
    run.set_defaults(fn=_cmd_run)

    train = sub.add_parser("train", help="train a Stable-Baselines3 agent behind a safety filter (the 'rl' extra)", **fmt)
    train.add_argument("env_id", help="a registered env id (see `safe-envs list`)")
    train.add_argument("--filter", default="none", help="safety filter the agent trains behind ('none': no filter)")
    train.add_argument("--algo", default="PPO", help="PPO | SAC | TD3 | A2C | DDPG")
    train.add_argument("--timesteps", type=int, default=10_000, help="environment steps of training")
    train.add_argument("--seed", type=int, default=0, help="seed of the env and the algorithm")
    train.add_argument("--config", default=None, help="YAML file overriding the env's default_config() (default: none, the thesis values)")
    train.add_argument("--out", default="runs/train", help="output folder (model.zip, monitor.csv, training.json, training.png)")
    train.add_argument("--n-envs", type=int, default=1, help="envs stepped together (K); on a native vector env the filter is batched")
    train.add_argument("--vec-env", default="auto", choices=("auto", "native", "dummy", "subproc"),
                       help="how K envs run: native vector env + batched filter, or SB3's DummyVecEnv/SubprocVecEnv of "
                            "filtered single envs; auto: native where the env and filter have it, else dummy")
    train.add_argument("--hyperparams", default=None, help="YAML mapping of keyword arguments for the SB3 algorithm (default: none)")
    train.set_defaults(fn=_cmd_train)

    rep = sub.add_parser("reproduce", help="reproduce a thesis study", **fmt)
    rep.add_argument("study", help="study name (see `safe-envs list`)")
    rep.add_argument("--trials", type=int, default=None, help="trials per row (default: the study config's `trials`)")
    rep.add_argument("--seed", type=int, default=None, help="root seed of the trials (default: the study config's `seed`)")
    rep.add_argument("--workers", type=int, default=1, help="parallel worker processes (≥ 1) of the loky backend")
    rep.add_argument("--backend", default="loky", choices=("loky", "dask"),
                     help="where trials run: loky (processes on this machine) or dask (tasks on a running Dask cluster, the 'dask' extra)")
    rep.add_argument("--scheduler", default=None, help="address of the Dask scheduler for --backend dask, e.g. tcp://10.0.0.5:8786 (default: none)")
    rep.add_argument("--out", default=None, help="output folder (default: results/<study>/, results/<study>-quick/ with --quick)")
    rep.add_argument("--quick", action="store_true", help="a small run for smoke tests (the config's `quick` block)")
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
