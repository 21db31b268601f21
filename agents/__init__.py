"""RL agents (stable-baselines3) on highway-env and the replay env, with and without the
predicted futures of the neighbours as observation features.

- `agents.config`: YAML run configs with dotted command-line overrides.
- `agents.envs`: env factory, observation variants (`VARIANTS`), vectorisation.
- `agents.features`: `VehicleSetExtractor`, a per-vehicle encoder with pooling or attention.
- `agents.callbacks`: episode and online-prediction metrics to TensorBoard.
- `agents.train` / `agents.evaluate`: `python -m agents.train --config ...`,
  `python -m agents.evaluate RUN_DIR`.
"""

__all__: list[str] = []
