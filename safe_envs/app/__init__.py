"""The application layer: CLI, studies, rollouts, figures and video. Nothing below it imports it."""
