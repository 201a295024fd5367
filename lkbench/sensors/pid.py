"""The PID lateral-correction feature: a classical controller's output, given to the policy to read.

Following the paper, the PID output is an *observation feature only*: it is never added to the
steering command. The policy may learn to use it (or not); steering comes from the policy alone.

The error fed in is the corrective error in metres, ``e = -offset_m`` with the lateral offset
positive to the right of the lane centre, so a car right of centre gets a negative (steer left)
correction, matching highway-env's positive-steers-right convention.
"""

from __future__ import annotations

from lkbench.scenario import Pid

__all__ = ["PIDFeature"]


def _clip(value: float, limit: float) -> float:
    return min(max(value, -limit), limit)


class PIDFeature:
    """A discrete PID on the lateral error, with a clipped integral and a clipped output.

    ``u = kp e + ki I + kd (e - e_prev) / dt``, where the integral is updated *before* the output is
    formed, ``I = clip(I + e dt, -i_max, i_max)``, and ``u`` is clipped to ``[-u_max, u_max]``. The
    derivative term is 0 on the first step after :meth:`reset` (there is no previous error).

    :param pid: gains per metre of error, the integral and output limits.
    :param dt_s: time between two :meth:`step` calls in seconds (the policy period).
    """

    def __init__(self, pid: Pid, dt_s: float):
        if dt_s <= 0:
            raise ValueError(f"dt_s: {dt_s!r} is out of range (allowed: > 0)")
        self.pid = pid
        self.dt_s = float(dt_s)
        self.integral = 0.0
        self.previous_error_m: float | None = None

    def reset(self) -> None:
        """Forget the integral and the previous error (call at every episode start)."""
        self.integral = 0.0
        self.previous_error_m = None

    def step(self, error_m: float) -> float:
        """Advance one period with the corrective error ``error_m`` and return the clipped output."""
        pid, error_m = self.pid, float(error_m)
        self.integral = _clip(self.integral + error_m * self.dt_s, pid.i_max)
        derivative = 0.0 if self.previous_error_m is None else (error_m - self.previous_error_m) / self.dt_s
        self.previous_error_m = error_m
        u = pid.kp * error_m + pid.ki * self.integral + pid.kd * derivative
        return _clip(u, pid.u_max)

    def scaled(self, u: float) -> float:
        """An output of :meth:`step` mapped to [-1, 1] (``u / u_max``) for the observation."""
        return float(u) / self.pid.u_max
