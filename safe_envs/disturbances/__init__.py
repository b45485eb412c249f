"""Seeded exogenous disturbance models shared by scenarios (wind fields, gusts)."""

from safe_envs.disturbances.gusts import GustField

__all__ = ["GustField"]
