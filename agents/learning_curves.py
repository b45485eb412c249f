"""Learning curves of several ``safe-envs train`` runs in one figure (return and cost vs steps).

    python -m agents.learning_curves runs/rl/none runs/rl/cbf runs/rl/ra-cbf --out curves.png

Each run folder holds the ``monitor.csv`` and ``training.json`` that ``train`` wrote; a run is
labelled by its filter. Also prints, per run, the mean return and cost of its first and last
``--window`` episodes. Reads CSV files only: no torch or SB3 needed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from agents.sb3 import plot_learning_curves, read_monitor
from safe_envs.errors import ConfigError


def summarize(run: Path, window: int) -> dict:
    """Episodes, and mean return / cost / interventions of the first and last ``window`` episodes."""
    cols = read_monitor(run / "monitor.csv")
    if not len(cols["r"]):
        raise ConfigError(f"{run / 'monitor.csv'} holds no finished episode")
    first, last = slice(0, window), slice(-window, None)
    return {
        "episodes": len(cols["r"]),
        "steps": int(cols["steps"][-1]),
        **{f"{name}_{part}": float(np.mean(cols[key][s])) for name, key in (("return", "r"), ("cost", "episode_cost"),
           ("interventions", "episode_interventions")) for part, s in (("first", first), ("last", last))},
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="folders written by `safe-envs train`")
    parser.add_argument("--out", required=True, help="figure file (PNG)")
    parser.add_argument("--window", type=int, default=40, help="episodes in each running mean and summary")
    parser.add_argument("--title", default="", help="figure title")
    args = parser.parse_args(argv)
    runs = [Path(r) for r in args.runs]
    labels = [json.loads((r / "training.json").read_text())["filter"] for r in runs]
    for label, run in zip(labels, runs):
        s = summarize(run, args.window)
        print(f"{label}: {s['episodes']} episodes, {s['steps']} steps; first/last {args.window} episodes: "
              f"return {s['return_first']:.3f} → {s['return_last']:.3f}, cost {s['cost_first']:.2f} → {s['cost_last']:.2f}, "
              f"interventions {s['interventions_first']:.1f} → {s['interventions_last']:.1f}")
    figure = plot_learning_curves({label: run / "monitor.csv" for label, run in zip(labels, runs)}, Path(args.out),
                                  title=args.title, window=args.window)
    print(f"wrote {figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
