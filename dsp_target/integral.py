"""The error integral of the PID-family laws, in float32 with conditional integration.

    S_k = S_{k−1} + Ts·E_k, kept only for the joints whose drive did not saturate

(the anti-windup rule of every law here; the adaptive law keeps its own integrals of the
five gains the same way). :meth:`ConditionalIntegral.advance` gives this tick's S_k;
:meth:`ConditionalIntegral.commit` keeps it once the output stage knows which drives
clipped.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

F32 = np.float32
FloatArray = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]


class ConditionalIntegral:
    """∫E dt per joint (rad·s, float32), advanced each tick and committed where not saturated."""

    def __init__(self, n_joints: int, period_s: float) -> None:
        self._ts = F32(period_s)
        self._value = np.zeros(n_joints, dtype=F32)
        self._next = np.zeros(n_joints, dtype=F32)
        self._keep = np.zeros(n_joints, dtype=np.bool_)

    @property
    def value(self) -> FloatArray:
        """The committed S (a read-only view)."""
        view = self._value.view()
        view.flags.writeable = False
        return view

    def reset(self) -> None:
        """Back to zero."""
        self._value.fill(0.0)
        self._next.fill(0.0)

    def advance(self, error_rad: FloatArray) -> FloatArray:
        """S_{k−1} + Ts·E_k (float32 (n,), overwritten next call); not kept until committed."""
        np.multiply(error_rad, self._ts, out=self._next)
        self._next += self._value
        return self._next

    def commit(self, saturated: BoolArray) -> None:
        """Keep the advanced value for the joints not ``saturated``."""
        np.logical_not(saturated, out=self._keep)
        np.copyto(self._value, self._next, where=self._keep)
