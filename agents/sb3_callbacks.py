"""SB3 callbacks of ``safe-envs train`` (the ``rl`` extra)."""

from __future__ import annotations

from stable_baselines3.common.callbacks import BaseCallback


class TqdmProgress(BaseCallback):
    """A tqdm bar over the environment steps of training (SB3's own bar needs ``rich``, not a dependency)."""

    def __init__(self, total: int, desc: str = "training") -> None:
        super().__init__(verbose=0)
        self.total = int(total)
        self.desc = desc
        self.bar = None

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        self.bar = tqdm(total=self.total, desc=self.desc, unit="step")

    def _on_step(self) -> bool:
        # num_timesteps counts every sub-env's step, so the bar advances by K per vector step
        self.bar.update(min(self.model.num_timesteps, self.total) - self.bar.n)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()
