"""Unit disk with a constant unit-speed flow of direction theta ~ U[0, 2 pi)."""

from __future__ import annotations

import numpy as np

from .base import SCENARIOS, Flow, Scenario


@SCENARIOS.register("circle")
class Circle(Scenario):
    name = "circle"
    flow_param = "theta"
    default_width = 0.1  # 0.05 of the diameter

    def flow(self, theta: float) -> Flow:
        d = (float(np.cos(theta)), float(np.sin(theta)))
        v = np.broadcast_to(np.asarray(d), (self.domain.n, 2)).copy()
        return Flow({"theta": float(theta % (2 * np.pi))}, v, d)

    def sample_flow(self, rng: np.random.Generator) -> Flow:
        return self.flow(rng.uniform(0.0, 2 * np.pi))

    def flow_hypotheses(self, n_angles: int = 36) -> list[Flow]:
        return [self.flow(t) for t in np.arange(n_angles) * 2 * np.pi / n_angles]
