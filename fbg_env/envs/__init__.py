"""The Gymnasium environment (one module per version, e.g. :mod:`.ureteroscope_v0`), its task
(:mod:`.task`: reward, cost and the force limit) and its observation types (:mod:`.observation`)."""
