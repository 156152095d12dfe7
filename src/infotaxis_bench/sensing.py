"""Observations D = {(x_k, d_k)}: one robot's (or the team's) sensor readings.

`Observations` holds one variable-size set; `pad` stacks several into tensors with a padding
mask for batched encoders. Units: `x` in the domain's length units, `d` in field units,
`sigma` the (absolute) sensor noise standard deviation in field units.

An `Observations` is immutable: `x` and `d` are read-only copies of what it was given (so a
NaN written into the caller's arrays later never reaches a posterior), every value is finite
and `sigma` is a finite positive number. Shapes must match exactly (`x (k, 2)`, `d (k,)`;
nothing is reshaped: an `[xs, ys]` array of shape (2, k) is refused, not scrambled into
points) and booleans are not numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import has_bool, is_number
from .errors import UserInputError


@dataclass(frozen=True)
class Observations:
    x: np.ndarray  # (k, 2)
    d: np.ndarray  # (k,)
    sigma: float = 0.02

    def __post_init__(self) -> None:
        if has_bool(self.x) or has_bool(self.d):
            raise UserInputError(
                "observations need points x and readings d as numbers, not booleans"
            )
        try:
            x = np.array(self.x, dtype=float)
            d = np.array(self.d, dtype=float)
        except (TypeError, ValueError) as exc:
            raise UserInputError(
                f"observations need points x (k, 2) and readings d (k,) as numbers ({exc})"
            ) from None
        if x.shape == (0,):  # `[]`: no points
            x = x.reshape(0, 2)
        if x.ndim != 2 or x.shape[1] != 2:
            hint = "; for an [xs, ys] array pass its transpose" if x.shape[:1] == (2,) else ""
            raise UserInputError(
                f"observations need points x of shape (k, 2), one row [x, y] per point, got "
                f"shape {x.shape}{hint}"
            )
        if d.ndim != 1:
            raise UserInputError(
                f"observations need readings d of shape (k,), one per point, got shape {d.shape}"
            )
        if len(x) != len(d):
            raise UserInputError(
                f"observations need one reading per point: {len(x)} points, {len(d)} readings"
            )
        if not np.all(np.isfinite(x)) or not np.all(np.isfinite(d)):
            raise UserInputError("observations contain NaN or infinite values")
        sigma = float(self.sigma) if is_number(self.sigma) else float("nan")
        if not (np.isfinite(sigma) and sigma > 0):
            raise UserInputError(
                f"sensor noise sigma must be positive and finite, got {self.sigma!r}"
            )
        x.setflags(write=False)  # copies (np.array), made read-only: nothing aliases them
        d.setflags(write=False)
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "d", d)
        object.__setattr__(self, "sigma", sigma)

    def __len__(self) -> int:
        return len(self.d)

    def concat(self, other: Observations) -> Observations:
        return Observations(
            np.vstack([self.x, other.x]), np.concatenate([self.d, other.d]), self.sigma
        )

    @classmethod
    def empty(cls, sigma: float = 0.02) -> Observations:
        return cls(np.zeros((0, 2)), np.zeros(0), sigma)


def pad(obs: list[Observations]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stack sets into `x (b, K, 2)`, `d (b, K)`, `mask (b, K)` (True = real token)."""
    K = max(1, max(len(o) for o in obs))
    b = len(obs)
    x = np.zeros((b, K, 2))
    d = np.zeros((b, K))
    mask = np.zeros((b, K), dtype=bool)
    for i, o in enumerate(obs):
        x[i, : len(o)] = o.x
        d[i, : len(o)] = o.d
        mask[i, : len(o)] = True
    return x, d, mask
