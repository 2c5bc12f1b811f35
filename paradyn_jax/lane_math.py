"""Elementary functions written as plain arithmetic, for code that runs across lanes.

On the CPU, XLA computes ``atan2``, ``asin``, ``sin``, ``pow`` and ``log`` by calling the
scalar C library routine once per element, while multiplication, division, ``sqrt`` and
``exp`` run on whole vectors of lanes. The sweep's lane step therefore keeps those calls out
of its hot loops: these functions (``arctan2``, ``arcsin``, ``log``) take their place there
(benchmarks/README.md, "No C-library call left in the lane step").
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

# Cephes' rational approximation of atan on [-tan(pi/8), tan(pi/8)] (atan.c), and the low
# bits of pi/2 that its reductions add back.
_ATAN_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
           -1.228866684490136173410e2, -6.485021904942025371773e1)
_ATAN_Q = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
           4.853903996359136964868e2, 1.945506571482613964425e2)
_PI_2_LOW = 6.123233995736765886130e-17


def arctan2(y: Array, x: Array) -> Array:
    """``atan2(y, x)`` in (-pi, pi], rad, as plain arithmetic: ``|y|/|x|`` or its inverse
    reduced to [0, 1], then to [-tan(pi/8), tan(pi/8)] and Cephes' rational function there.

    The right-hand side's angle of attack (:func:`paradyn_jax.aero.aerodynamic_rows`): with
    ``jnp.arctan2`` it took 13 % of a sweep's CPU time. Within 3 ulp of ``numpy.arctan2``
    (mostly within 1), its gradient within a few ulp of ``(x, -y) / (x^2 + y^2)``
    (tests/test_lane_math.py); ``atan2(0, 0) = 0`` with finite gradients."""
    ax, ay = jnp.abs(x), jnp.abs(y)
    swap = ay > ax
    num, den = jnp.where(swap, ax, ay), jnp.where(swap, ay, ax)
    t = num / jnp.where(den > 0, den, 1.0)                   # in [0, 1]
    big = t > 0.41421356237309503                            # tan(pi/8)
    z = jnp.where(big, (t - 1.0) / (t + 1.0), t)
    zz = z * z
    P, Q = _ATAN_P, _ATAN_Q
    p = (((P[0] * zz + P[1]) * zz + P[2]) * zz + P[3]) * zz + P[4]
    q = ((((zz + Q[0]) * zz + Q[1]) * zz + Q[2]) * zz + Q[3]) * zz + Q[4]
    r = z + z * (zz * p / q)
    r = jnp.where(big, (jnp.pi / 4 + 0.5 * _PI_2_LOW) + r, r)
    r = jnp.where(swap, (jnp.pi / 2 + _PI_2_LOW) - r, r)
    r = jnp.where(x < 0, (jnp.pi + 2 * _PI_2_LOW) - r, r)
    return jnp.where(jnp.signbit(y), -r, r)


def arcsin(x: Array) -> Array:
    """``asin(x)`` for ``x`` in [-1, 1], rad: ``atan2(x, sqrt((1 - x)(1 + x)))`` with
    :func:`arctan2` (the product keeps ``1 - x^2`` accurate near the ends). Within 3 ulp of
    ``numpy.arcsin``, 98 % within 1 (tests/test_lane_math.py); the sweep engine turns the
    pitch signal's ``sin(theta)`` into ``theta`` with it at each turning point."""
    return arctan2(x, jnp.sqrt((1.0 - x) * (1.0 + x)))


# Cephes' rational approximation of log(1 + f) - f + f^2 / 2 on [sqrt(1/2) - 1, sqrt(2) - 1]
# (log.c), and ln 2 split into a part exact in a few bits and the rest.
_LOG_P = (1.01875663804580931796e-4, 4.97494994976747001425e-1, 4.70579119878881725854e0,
          1.44989225341610930846e1, 1.79368678507819816313e1, 7.70838733755885391666e0)
_LOG_Q = (1.12873587189167450590e1, 4.52279145837532221105e1, 8.29875266912776603211e1,
          7.11544750618563894466e1, 2.31251620126765340583e1)
_LN2_HIGH, _LN2_LOW = 0.693359375, -2.121944400546905827679e-4


def log(x: Array) -> Array:
    """Natural logarithm: ``x = m 2^e`` (``frexp``, ``m`` moved into [sqrt(1/2), sqrt(2))),
    then Cephes' rational function of ``f = m - 1``. Within 1 ulp of ``numpy.log`` for
    normal positive numbers (tests/test_lane_math.py); ``log(0) = -inf``,
    ``log(inf) = inf``, NaN below zero. Subnormal inputs count as zero (XLA's CPU flushes
    them). The lane controller's PID factor takes it
    (:func:`paradyn_jax.runge_kutta.control_step_lanes`)."""
    m, e = jnp.frexp(x)
    e = e.astype(x.dtype)
    low = m < 0.70710678118654752440
    e = jnp.where(low, e - 1.0, e)
    f = jnp.where(low, 2.0 * m - 1.0, m - 1.0)
    z = f * f
    P, Q = _LOG_P, _LOG_Q
    p = ((((P[0] * f + P[1]) * f + P[2]) * f + P[3]) * f + P[4]) * f + P[5]
    q = ((((f + Q[0]) * f + Q[1]) * f + Q[2]) * f + Q[3]) * f + Q[4]
    y = f * (z * p / q) + e * _LN2_LOW - 0.5 * z
    r = f + y + e * _LN2_HIGH
    r = jnp.where(x > 0, r, jnp.where(x == 0, -jnp.inf, jnp.nan))
    return jnp.where(x == jnp.inf, jnp.inf, r)
