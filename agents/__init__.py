"""Controllers and learning on FBGUreteroscope-v0: the episode loop (:mod:`agents.rollout`), the
scripted controller, demonstrations, the Lagrangian wrapper, the ablation, SB3 training
(:mod:`agents.sb3`) and the ``fbg`` command line (:mod:`agents.cli`)."""
