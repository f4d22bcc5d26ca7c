"""First-order filters, discretised by backward Euler at a fixed period (SPEC §3).

`LowPass` is g/(s+g); `PseudoDerivative` is g·s/(s+g). Both keep their state in private
fields, take one sample per `step()` and read no clock: the period is fixed at
construction because the control loop runs at one rate.
"""

from tsic_ros.validation import require_positive


class LowPass:
    """First-order low-pass g/(s+g): `y[k] = (y[k-1] + g·Ts·u[k]) / (1 + g·Ts)`."""

    def __init__(self, g_rad_s, ts_s, y0=0.0):
        require_positive('g_rad_s', g_rad_s)
        require_positive('ts_s', ts_s)
        self.g_rad_s = g_rad_s
        self.ts_s = ts_s
        self._a = 1.0 / (1.0 + g_rad_s * ts_s)
        self._b = g_rad_s * ts_s * self._a
        self._y = y0

    def step(self, u):
        """Filter one sample `u`; returns the output in the units of `u`."""
        self._y = self._a * self._y + self._b * u
        return self._y

    @property
    def output(self):
        return self._y

    def reset(self, y0=0.0):
        self._y = y0


class PseudoDerivative:
    """Pseudo-derivative g·s/(s+g): `w[k] = (w[k-1] + g·(x[k] − x[k-1])) / (1 + g·Ts)`.

    The first sample after `reset()` only primes the previous input, so a non-zero starting
    angle does not produce a velocity spike.
    """

    def __init__(self, g_rad_s, ts_s):
        require_positive('g_rad_s', g_rad_s)
        require_positive('ts_s', ts_s)
        self.g_rad_s = g_rad_s
        self.ts_s = ts_s
        self._a = 1.0 / (1.0 + g_rad_s * ts_s)
        self._ga = g_rad_s * self._a
        self._w = 0.0
        self._x_prev = None

    def step(self, x):
        """Differentiate one sample `x`; returns d/dt of `x` per second."""
        x_prev = self._x_prev
        self._x_prev = x
        if x_prev is None:
            return self._w
        self._w = self._a * self._w + self._ga * (x - x_prev)
        return self._w

    @property
    def output(self):
        return self._w

    def reset(self, x0=None, w0=0.0):
        """Forget the history; `x0` primes the previous input when known."""
        self._x_prev = x0
        self._w = w0
