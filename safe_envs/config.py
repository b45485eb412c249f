"""Configuration handling: ``default_config()`` + ``configure()`` à la highway-env, plus safe YAML.

Each env class owns its defaults in one ``default_config()``; a user overrides them with kwargs,
a dict, or a YAML file. Keys are checked against the defaults, so a typo is an error instead of a
silently ignored setting. Nested dicts merge key by key.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Mapping

import yaml

from safe_envs.errors import ConfigError


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Load a YAML mapping with ``yaml.safe_load``; malformed files raise :class:`ConfigError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path}: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file {path} is not UTF-8 text (a binary file?): {exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"malformed YAML in {path}: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path} must contain a YAML mapping at the top level, got {type(data).__name__}")
    return data


def merge_config(
    base: Mapping[str, Any], override: Mapping[str, Any], *, strict: bool = True, where: str = "config"
) -> dict[str, Any]:
    """Return ``base`` updated by ``override`` (deep for nested dicts).

    With ``strict`` every key of ``override`` must exist in ``base``; values whose default is a
    dict must be overridden by a dict, or by None to switch that optional section off. Keys under
    a default of ``{}`` are free-form (open maps).
    """
    out = copy.deepcopy(dict(base))
    for key, value in override.items():
        if key not in out:
            if strict and base:
                raise ConfigError(f"unknown {where} key {key!r}; valid keys: {sorted(base)}")
            out[key] = copy.deepcopy(value)
            continue
        default = out[key]
        if isinstance(default, dict) and value is not None:  # None switches an optional section off
            if not isinstance(value, Mapping):
                raise ConfigError(f"{where}.{key} must be a mapping, got {type(value).__name__}")
            out[key] = merge_config(default, value, strict=strict and bool(default), where=f"{where}.{key}")
        else:
            out[key] = copy.deepcopy(value)
    return out


def resolve_config(defaults: Mapping[str, Any], *overrides: Mapping[str, Any] | str | Path | None) -> dict:
    """Apply overrides in order; a str/Path override is a YAML file."""
    config = copy.deepcopy(dict(defaults))
    for override in overrides:
        if override is None:
            continue
        if isinstance(override, (str, Path)):
            override = load_yaml(override)
        if not isinstance(override, Mapping):
            raise ConfigError(f"a config override must be a mapping or a YAML path, got {type(override).__name__}")
        config = merge_config(config, override)
    return config


def configs_dir() -> Path:
    """The folder holding the study YAML files (source checkout, or the installed data files)."""
    import sys

    here = Path(__file__).resolve().parent.parent / "configs"
    if here.is_dir():
        return here
    installed = Path(sys.prefix) / "share" / "safe-envs" / "configs"
    if installed.is_dir():
        return installed
    raise ConfigError("cannot find the configs/ folder (neither in the source tree nor installed)")
