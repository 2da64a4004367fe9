"""FBGUreteroscope: a Gymnasium environment for force-aware control of a flexible ureteroscope
sensed by a helically wrapped single-core FBG fiber.

``import fbg_env`` registers the environment ids in :data:`ENV_IDS` (idempotently)::

    import gymnasium as gym
    import fbg_env

    env = gym.make("FBGUreteroscope-v0", estimator="oracle")

``gym.make_vec("FBGUreteroscope-v0", num_envs=N, vectorization_mode="vector_entry_point")``
makes the native batched env (:mod:`fbg_env.envs.ureteroscope_vector`; ``num_workers=W`` spreads
it over W processes, this one and W - 1 workers, :mod:`fbg_env.envs.sharded_vector`).

``gym.make("fbg_env:FBGUreteroscope-v0")`` works without the import (Gymnasium imports the module
named before the colon), which is what subprocess workers need.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

#: Every environment id this package registers.
ENV_IDS: tuple[str, ...] = ("FBGUreteroscope-v0",)

_ENTRY_POINTS = {"FBGUreteroscope-v0": "fbg_env.envs.ureteroscope_v0:FBGUreteroscopeEnv"}
_VECTOR_ENTRY_POINTS = {"FBGUreteroscope-v0": "fbg_env.envs.ureteroscope_vector:make_vector_env"}
_MAX_EPISODE_STEPS = {"FBGUreteroscope-v0": 400}


def register_envs() -> None:
    """Register :data:`ENV_IDS` with Gymnasium (safe to call more than once)."""
    for env_id in ENV_IDS:
        if env_id not in registry:
            register(
                id=env_id,
                entry_point=_ENTRY_POINTS[env_id],
                vector_entry_point=_VECTOR_ENTRY_POINTS[env_id],
                max_episode_steps=_MAX_EPISODE_STEPS[env_id],
            )


register_envs()

__all__ = ["ENV_IDS", "__version__", "register_envs"]
