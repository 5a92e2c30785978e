"""The paper's Adam settings: iterations, cosine-annealed learning rate, β, penalty weights, gradient route."""

from __future__ import annotations

import math
from dataclasses import dataclass

from flipnlp.errors import InputError
from flipnlp.problem import Problem

GRAD_ROUTES = ("casadi", "torch", "adjoint")


@dataclass(frozen=True)
class AdamSettings:
    """Optimiser settings; :meth:`from_case` reads the case's ``[adam]`` table."""

    iterations: int
    lr_max: float
    lr_min: float
    betas: tuple[float, float]
    terminal_weight: float
    path_weight: float
    grad: str = "casadi"

    def __post_init__(self):
        """Refuse impossible settings with a one-line :class:`~flipnlp.errors.InputError` naming the parameter (the
        case file's ``[adam]`` table is checked when it loads, so a failure here is an argument's)."""
        b1, b2 = self.betas
        checks = (
            ("iterations", isinstance(self.iterations, int) and self.iterations >= 1, "must be an integer >= 1"),
            ("lr_max", 0 < self.lr_max < math.inf, "must be a positive number"),
            ("lr_min", 0 < self.lr_min <= self.lr_max, "must be positive and <= `lr_max`"),
            ("betas", 0 <= b1 < 1 and 0 <= b2 < 1, "must lie in [0, 1)"),
            ("terminal_weight", 0 < self.terminal_weight < math.inf, "must be a positive number"),
            ("path_weight", 0 <= self.path_weight < math.inf, "must be a non-negative number"),
            ("grad", self.grad in GRAD_ROUTES, f"expected one of {GRAD_ROUTES}, got {self.grad!r}"),
        )
        for name, ok, message in checks:
            if not ok:
                raise InputError(f"`{name}`: {message}")

    @classmethod
    def from_case(cls, problem: Problem, **overrides) -> AdamSettings:
        a = problem.case.adam
        values = dict(
            iterations=a.iterations,
            lr_max=a.lr_max,
            lr_min=a.lr_min,
            betas=(a.beta1, a.beta2),
            terminal_weight=a.terminal_weight,
            path_weight=a.path_weight,
        )
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)
