"""The trapezoidal rule, written once: the NLP's dynamics defects, the covariance propagation's
Jacobians and the simulator's implicit step all come from :func:`defect`."""

from __future__ import annotations


def defect(start, end, rate_start, rate_end, dt):
    """``G = end - start - dt/2 (rate_start + rate_end)``: zero when ``end`` follows from ``start`` by the
    implicit trapezoid over ``dt``. Linear in its first four arguments, so applied to Jacobians
    (``defect(I, 0, A, 0, dt)`` = dG/dstart) it gives the Jacobians of G."""
    return end - start - dt / 2 * (rate_start + rate_end)
