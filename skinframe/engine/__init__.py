"""The engine: a running skin (:mod:`~skinframe.engine.skin`), the tick's stages
(:mod:`~skinframe.engine.stages`), the scheduler and its clocks, valve modulation and
telemetry."""
