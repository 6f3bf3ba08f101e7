"""Discrete SISO polynomial models shared by the controllers and the simulators.

One :class:`PolyModel` object describes a sampled plant
``A(z^-1) y(k) = z^-d B(z^-1) u(k)``. The GPC is designed from it and the flow
simulator runs it, so a test can hand the controller one model and the plant another
on purpose.
"""

from dataclasses import dataclass

import numpy as np


def _as_coefficients(values, name):
    arr = np.atleast_1d(np.asarray(values, dtype=float))
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f'{name} must be a non-empty list of coefficients')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} has a non-finite coefficient: {arr.tolist()}')
    return arr


@dataclass(frozen=True)
class PolyModel:
    """``A(z^-1) y(k) = z^-delay B(z^-1) u(k)``, sampled every ``sample_time_s``.

    a: coefficients of A in powers of z^-1 from z^0, ``[1, a1, ..., a_na]`` (monic).
    b: coefficients of B in powers of z^-1 from z^0, ``[b0, b1, ...]``; a leading 0 is
       the natural one-sample delay of a sampled (zero-order-hold) plant.
    delay: extra whole samples of dead time, d >= 0.
    sample_time_s: sampling period [s].
    The units of u and y are the model's own (the flow model: duty [%] to flow [l/min]).
    """

    a: tuple
    b: tuple
    delay: int = 0
    sample_time_s: float = 1.0

    def __post_init__(self):
        a = _as_coefficients(self.a, 'A')
        b = _as_coefficients(self.b, 'B')
        if a[0] == 0.0:
            raise ValueError('A must have a non-zero leading coefficient (monic: a0 = 1)')
        if not np.isclose(a[0], 1.0):
            raise ValueError(f'A must be monic (a0 = 1), got a0 = {a[0]}')
        if int(self.delay) != self.delay or self.delay < 0:
            raise ValueError(f'delay must be a whole number of samples >= 0, got {self.delay}')
        if not np.isfinite(self.sample_time_s) or self.sample_time_s <= 0.0:
            raise ValueError(f'sample_time_s must be > 0, got {self.sample_time_s}')
        if not np.any(b != 0.0):
            raise ValueError('B is all zeros: the input has no effect on the output')
        if self.delay == 0 and b[0] != 0.0:
            raise ValueError(
                'B has a direct feed-through term (b0 != 0) and delay = 0: y(k) would depend '
                'on u(k); write the natural sampling delay as a leading 0 in B or use delay >= 1')
        object.__setattr__(self, 'a', tuple(a.tolist()))
        object.__setattr__(self, 'b', tuple(b.tolist()))
        object.__setattr__(self, 'delay', int(self.delay))
        object.__setattr__(self, 'sample_time_s', float(self.sample_time_s))

    @property
    def na(self):
        """Order of A."""
        return len(self.a) - 1

    @property
    def numerator(self):
        """Coefficients of ``z^-d B(z^-1)`` from z^0: leading zeros carry all the delay."""
        return np.concatenate([np.zeros(self.delay), np.asarray(self.b)])

    def with_delay(self, extra):
        """Return the same plant seen through ``extra`` more samples of delay."""
        return PolyModel(self.a, self.b, self.delay + int(extra), self.sample_time_s)

    def poles(self):
        """Roots of ``z^na A(z^-1)``."""
        return np.roots(self.a)

    def dc_gain(self):
        """Static gain B(1)/A(1); inf for a model with a pole at z = 1."""
        a1 = float(np.sum(self.a))
        b1 = float(np.sum(self.b))
        return np.inf if a1 == 0.0 else b1 / a1


def zoh_model(num, den, sample_time_s, dead_time_s=0.0):
    """The exact zero-order-hold sampling of ``num(s)/den(s) · e^(-dead_time_s s)``.

    num, den: coefficients in descending powers of s (den of degree >= num's);
    sample_time_s: Ts [s]; dead_time_s: a whole number of samples [s] (a fractional
    delay needs the modified z-transform, which this does not do).
    Returns a :class:`PolyModel` with ``delay = dead_time_s / Ts`` and B from z^0, so a
    strictly proper plant gets the leading 0 of its sampling delay: seed 002's printed
    ``P(z) = N(z)/D(z) z^-k`` of relative degree 1 is ``b = [0, n0, n1, ...]``, delay k.
    """
    num = _as_coefficients(num, 'numerator')
    den = _as_coefficients(den, 'denominator')
    if den[0] == 0.0:
        raise ValueError('the denominator must have a non-zero leading coefficient')
    if np.trim_zeros(num, 'f').size > den.size:
        raise ValueError('the continuous model must be proper (deg num <= deg den)')
    if not np.isfinite(sample_time_s) or sample_time_s <= 0.0:
        raise ValueError(f'sample_time_s must be > 0, got {sample_time_s}')
    samples = dead_time_s / sample_time_s
    if not np.isfinite(samples) or samples < -1e-9 or abs(samples - round(samples)) > 1e-9:
        raise ValueError(f'dead time {dead_time_s} s is not a whole number of samples of '
                         f'{sample_time_s} s')
    # Imported here: scipy.signal takes about 1 s to import, which a node that never
    # samples a continuous model (the flow controller, the flow plant) need not pay at start.
    from scipy.signal import cont2discrete
    bd, ad, _ = cont2discrete((num, den), sample_time_s, method='zoh')
    b = np.atleast_1d(np.squeeze(bd)).astype(float)
    a = np.atleast_1d(np.squeeze(ad)).astype(float)
    b, a = b / a[0], a / a[0]
    # A strictly proper plant samples to b0 = 0; round-off may leave a tiny residue that
    # would read as a direct feed-through.
    if abs(b[0]) < 1e-12 * max(1.0, float(np.max(np.abs(b)))):
        b[0] = 0.0
    return PolyModel(a=a, b=b, delay=int(round(samples)), sample_time_s=sample_time_s)


class PolySimulator:
    """Runs a :class:`PolyModel` one sample at a time.

    ``step(u_prev)`` takes the input held over the last sample period and returns the
    new output, so ``y(k) = -a1 y(k-1) - ... + n1 u(k-1) + n2 u(k-2) + ...`` where n is
    :attr:`PolyModel.numerator`. The model must be strictly proper (n0 = 0).
    """

    def __init__(self, model, y0=0.0, u0=0.0):
        num = model.numerator
        if num[0] != 0.0:
            raise ValueError('the simulated model must be strictly proper (b0 = 0 or delay >= 1)')
        self.model = model
        self._a = np.asarray(model.a[1:])
        self._n = num[1:]
        self.reset(y0, u0)

    def reset(self, y0=0.0, u0=0.0):
        """Start from rest at output ``y0`` with input ``u0`` held forever before."""
        self._y = np.full(len(self._a), float(y0))
        self._u = np.full(len(self._n), float(u0))
        self.y = float(y0)

    def step(self, u_prev):
        """Advance one sample with ``u_prev`` held over it; return y(k)."""
        # The histories shift in place: np.roll's two new arrays a sample cost more than
        # the sample's arithmetic (a simulated record steps this tens of thousands of times).
        self._u[1:] = self._u[:-1]
        self._u[0] = u_prev
        y = float(self._n @ self._u - self._a @ self._y) if self._a.size else float(
            self._n @ self._u)
        if self._y.size:
            self._y[1:] = self._y[:-1]
            self._y[0] = y
        self.y = y
        return y


#: Spray-liquid flow of seed 000 (eq 14): duty Dv [%] to flow [l/min], Ts = 0.3 s.
#: Poles 0.9987, 0.7608, -0.2925: the valve plunger is a near-integrator.
SEED_FLOW_MODEL = PolyModel(a=(1.0, -1.467, 0.2452, 0.2222), b=(0.0, 0.0, 0.0, 0.00277, 0.0001954),
                            delay=0, sample_time_s=0.3)

#: Samples of delay the sampled loop adds on top of the plant: the controller acting at t_k
#: uses the last measurement published before t_k, y(k-1) (the seed's computational delay).
LOOP_DELAY = 1
