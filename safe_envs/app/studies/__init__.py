"""Reproductions of the thesis's studies (``safe-envs reproduce STUDY``)."""

from safe_envs.app.studies.base import STUDIES, StudyContext, StudyResult, TrialStore, reproduce, run_trials

__all__ = ["STUDIES", "StudyContext", "StudyResult", "TrialStore", "reproduce", "run_trials"]
