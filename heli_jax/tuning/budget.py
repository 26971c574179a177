"""What a tuning run may spend: ``Budget`` (steps, simulated run-steps, wall time),
applied by ``heli_jax.tuning.minimise``."""

from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass(frozen=True)
class Budget:
    """What a run may spend; it stops at whichever limit comes first.

    Attributes:
      steps: strategy steps (iterations or generations) in all, counted from step 0.
      run_steps: simulated run-steps (runs x samples per run, ``Problem.run_steps``) in
        all; a step starts only while the run-steps spent plus the previous step's cost
        are within it (the first step always starts), so a run ends above it only when a
        step costs more than the one before (a line search, a probe).
      wall_s: seconds of the strategy's steps (callbacks excluded); a step starts only
        before the limit is reached.
    """

    steps: int | None = None
    run_steps: int | None = None
    wall_s: float | None = None

    def __post_init__(self):
        for name in ("steps", "run_steps"):
            value = getattr(self, name)
            if value is not None and (
                isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1
            ):
                raise ValueError(f"budget {name}={value!r} must be None or a positive integer")
        w = self.wall_s
        if w is not None and (
            isinstance(w, bool) or not isinstance(w, (int, float)) or not w > 0 or math.isnan(w)
        ):
            raise ValueError(f"budget wall_s={w!r} must be None or a positive number")
        if self.steps is None and self.run_steps is None and self.wall_s is None:
            raise ValueError("a budget needs at least one of steps, run_steps, wall_s")
