"""The coupling to highway-env (the optional ``highway`` extra): its road network and IDM traffic.

Importing this package without highway-env installed raises an ImportError that says how to
install it, so ``gym.make("safe_envs/HighwayMerge-v0")`` fails with that message.
"""

from __future__ import annotations

try:
    import highway_env  # noqa: F401  (the dependency this package couples to)
except ImportError as exc:  # pragma: no cover - exercised only where highway-env is absent
    raise ImportError(
        'safe_envs/HighwayMerge-v0 runs on highway-env, which is not installed: pip install -e ".[highway]"'
    ) from exc
