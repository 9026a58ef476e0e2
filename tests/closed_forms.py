"""Closed forms the tests compare against (imported by the test files, like tests/hard/cases.py)."""

import math


def ball_gap(t_end, h0, eps, g=9.81):
    """Gap (m) under a ball dropped from rest at h0 (m) above the floor, at t_end (s),
    bouncing with restitution eps under gravity g (m/s^2)."""
    v, t = math.sqrt(2 * g * h0), math.sqrt(2 * h0 / g)
    if t_end < t:
        return h0 - 0.5 * g * t_end ** 2
    s = eps * v
    while t_end >= t + 2 * s / g:
        t += 2 * s / g
        s *= eps
    return s * (t_end - t) - 0.5 * g * (t_end - t) ** 2
