"""Bounds on the flow controller's input: amplitude and rate, the constraints of every law."""

from dataclasses import dataclass
from functools import cached_property
import math


@dataclass(frozen=True)
class InputBounds:
    """Bounds on the input u and on its increment Δu per sample, in the model's u units.

    Any bound may be infinite: ``u_min = -inf`` is no lower bound (an integrating plant
    that is only limited above), ``du_min``/``du_max`` infinite is no rate bound. Only the
    finite ones become constraints of the QP. ``u_min < u_max`` and
    ``du_min <= 0 <= du_max`` (holding the input must be allowed); NaN is rejected.
    """

    u_min: float
    u_max: float
    du_min: float = -math.inf
    du_max: float = math.inf

    def __post_init__(self):
        for name in ('u_min', 'u_max', 'du_min', 'du_max'):
            if math.isnan(getattr(self, name)):
                raise ValueError(f'{name} is NaN')
        if self.u_min >= self.u_max:
            raise ValueError(f'u_min ({self.u_min}) must be below u_max ({self.u_max})')
        if self.du_min > 0.0 or self.du_max < 0.0 or self.du_min >= self.du_max:
            raise ValueError(
                f'Δu bounds must satisfy du_min <= 0 <= du_max with du_min < du_max, got '
                f'[{self.du_min}, {self.du_max}]')

    @property
    def rate_limited(self):
        """True when a finite Δu bound is set."""
        return math.isfinite(self.du_min) or math.isfinite(self.du_max)

    def clip(self, u_prev, u):
        """Nearest input to ``u`` within the bounds.

        Priority: when the two bounds conflict (``u_prev`` farther outside the amplitude
        range than one rate step, after the bounds were narrowed), the amplitude bound wins
        and the rate bound is broken for that step (:meth:`conflict` tells). A NaN ``u`` is
        the held input, ``u_prev`` within the amplitude bounds: holding always satisfies
        the rate bound.
        """
        if u != u:
            u = u_prev
        u = min(max(u, u_prev + self.du_min), u_prev + self.du_max)
        return min(max(u, self.u_min), self.u_max)

    def conflict(self, u_prev):
        """True when no input after ``u_prev`` meets both the amplitude and the rate
        bounds (one rate step cannot bring it back within [u_min, u_max])."""
        return u_prev + self.du_max < self.u_min or u_prev + self.du_min > self.u_max

    def violation(self, u_prev, u):
        """How far ``u`` (after ``u_prev``) is outside the amplitude or rate bounds, >= 0."""
        du = u - u_prev
        return max(0.0, u - self.u_max, self.u_min - u, du - self.du_max, self.du_min - du)

    @cached_property
    def span(self):
        """The amplitude range ``u_max - u_min``; when it is unbounded, the largest finite
        bound's magnitude (at least 1): the scale of the tolerances on u."""
        span = self.u_max - self.u_min
        if not math.isfinite(span):
            span = max([1.0] + [abs(b) for b in (self.u_min, self.u_max) if math.isfinite(b)])
        return span

    def on_bound(self, u):
        """True when ``u`` sits on a finite amplitude bound (within 1e-9 of :attr:`span`)."""
        lo, hi = self._on_bound_limits
        return u >= hi or u <= lo

    @cached_property
    def _on_bound_limits(self):
        # Computed once, not per step; an infinite bound's limit is NaN, never compared true.
        tol = 1e-9 * self.span
        return (self.u_min + tol if math.isfinite(self.u_min) else math.nan,
                self.u_max - tol if math.isfinite(self.u_max) else math.nan)
