"""Stable-baselines3 agents on FBGUreteroscope-v0: run settings (:mod:`.config`), the learning
curve (:mod:`.curve`), callbacks (:mod:`.callbacks`), resumable training (:mod:`.training`), one
run per seed on any backend (:mod:`.seeds`), evaluation (:mod:`.evaluation`) and
``fbg train-agent`` (:mod:`.cli`)."""

from agents.sb3.cli import build_parser, main_train_agent
from agents.sb3.config import AgentTrainConfig
from agents.sb3.curve import LearningCurve, plot_learning_curve
from agents.sb3.evaluation import evaluate_policy_stats
from agents.sb3.seeds import seed_dir, train_seeds
from agents.sb3.training import latest_checkpoint, make_eval_env, make_train_env, train_agent

__all__ = [
    "AgentTrainConfig",
    "LearningCurve",
    "build_parser",
    "evaluate_policy_stats",
    "latest_checkpoint",
    "main_train_agent",
    "make_eval_env",
    "make_train_env",
    "plot_learning_curve",
    "seed_dir",
    "train_agent",
    "train_seeds",
]
