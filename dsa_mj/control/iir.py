"""A scalar discrete-time SISO filter in transposed direct form II, for the 20 kHz loop.

    y[n] = (b0 + b1 z^-1 + ... + bN z^-N) / (1 + a1 z^-1 + ... + aN z^-N) u[n]

Transposed direct form II (state s_1..s_N, updated after the output):
    y[n]       = b0 u[n] + s_1[n]
    s_i[n+1]   = b_i u[n] - a_i y[n] + s_{i+1}[n]      (s_{N+1} = 0)

Orders 1-3 run unrolled in plain float arithmetic (no numpy per tick); higher orders use a loop.
"""

from __future__ import annotations

from collections.abc import Sequence


class IIRFilter:
    """y = B(z)/A(z) u with coefficients (b, a) in descending powers of z, a[0] != 0 (normalised here)."""

    def __init__(self, b: Sequence[float], a: Sequence[float]):
        b = [float(v) for v in b]
        a = [float(v) for v in a]
        if len(b) != len(a) or len(a) < 2:
            raise ValueError(f"IIRFilter needs len(b) == len(a) >= 2 (proper, order >= 1), got {b}, {a}")
        if a[0] == 0.0:
            raise ValueError("IIRFilter: a[0] must be non-zero")
        b = [v / a[0] for v in b]
        a = [v / a[0] for v in a]
        self.order = len(a) - 1
        self.b, self.a = tuple(b), tuple(a)
        n = self.order
        self._b0 = b[0]
        self._b1, self._a1 = b[1], a[1]
        self._b2, self._a2 = (b[2], a[2]) if n >= 2 else (0.0, 0.0)
        self._b3, self._a3 = (b[3], a[3]) if n >= 3 else (0.0, 0.0)
        self._s = [0.0] * n  # general-order state (orders > 3 only)
        self._s1 = self._s2 = self._s3 = 0.0
        # order 1 runs in the order-2 form with zero coefficients
        self.step = {1: self._step2, 2: self._step2, 3: self._step3}.get(n, self._step_n)

    @property
    def dc_gain(self) -> float:
        """B(1)/A(1); inf for a pole at z = 1."""
        den = sum(self.a)
        return sum(self.b) / den if den != 0.0 else float("inf")

    @property
    def state(self) -> tuple[float, ...]:
        """The state (s_1, ..., s_N)."""
        if self.order <= 3:
            return (self._s1, self._s2, self._s3)[: self.order]
        return tuple(self._s)

    def reset(self, u0: float = 0.0) -> None:
        """Steady state for a constant input u0 (output dc_gain u0); u0 must be 0 with a pole at z = 1."""
        g = self.dc_gain
        if u0 != 0.0 and g == float("inf"):
            raise ValueError("IIRFilter.reset: no steady state for a non-zero input with a pole at z = 1")
        y0 = g * u0 if u0 != 0.0 else 0.0
        s = [0.0] * (self.order + 2)
        for i in range(self.order, 0, -1):
            s[i] = self.b[i] * u0 - self.a[i] * y0 + s[i + 1]
        self._s = s[1 : self.order + 1]
        self._s1, self._s2, self._s3 = [*s[1 : self.order + 1], 0.0, 0.0, 0.0][:3]

    def _step2(self, u: float) -> float:
        y = self._b0 * u + self._s1
        self._s1 = self._b1 * u - self._a1 * y + self._s2
        self._s2 = self._b2 * u - self._a2 * y
        return y

    def _step3(self, u: float) -> float:
        y = self._b0 * u + self._s1
        self._s1 = self._b1 * u - self._a1 * y + self._s2
        self._s2 = self._b2 * u - self._a2 * y + self._s3
        self._s3 = self._b3 * u - self._a3 * y
        return y

    def _step_n(self, u: float) -> float:
        s, b, a = self._s, self.b, self.a
        y = b[0] * u + s[0]
        n = self.order
        for i in range(n - 1):
            s[i] = b[i + 1] * u - a[i + 1] * y + s[i + 1]
        s[n - 1] = b[n] * u - a[n] * y
        return y
