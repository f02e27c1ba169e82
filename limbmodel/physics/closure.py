"""Loop-closure residual and its Jacobians, evaluated by the compiled kernel.

The closure residual stacks FrameAnchor's ``log6(c1Mc2)`` of loop 1 (robot plane)
and loop 2 (radioulnar joint): 12 numbers, m for the linear parts and rad for the
angular ones. FrameAnchor's ``jacobian()`` is the relative-twist Jacobian; the
derivative of the residual is ``Jlog6(c1Mc2) · Ad(c2Mc1) · J_twist`` (``cpp/limb.hpp``).
"""

from __future__ import annotations

import numpy as np

from limbmodel.model.kernel import kernel_array
from limbmodel.model.limb import LimbModel


class ClosureEvaluator:
    """Evaluates the 12 closure equations and their Jacobians on the limb's kernel.

    :meth:`evaluate` returns ``residual`` (12,) at q and, with ``with_jacobian``, also sets
    ``jacobian`` (12, nq: the exact derivative of ``residual``) and ``twist_jacobian``
    (12, nq: the relative twist of each cut's frame 2 with respect to frame 1, in
    frame 1). :meth:`twist_jacobian_at` computes only the latter, as statics needs.
    """

    def __init__(self, limb: LimbModel):
        self.limb = limb
        nq = limb.nq
        self.residual = np.zeros(12)
        self.jacobian = np.zeros((12, nq))
        self.twist_jacobian = np.zeros((12, nq))

    def evaluate(self, q: np.ndarray, with_jacobian: bool = False) -> np.ndarray:
        """Compute the closure residual (m, rad) at q and, optionally, both Jacobians."""
        kernel = self.limb.kernel
        q = kernel_array(q, "q", (self.limb.nq,))
        if with_jacobian:
            self.residual, self.jacobian, self.twist_jacobian = kernel.closure_terms(q)
        else:
            self.residual = kernel.closure_residual(q)
        return self.residual

    def twist_jacobian_at(self, q: np.ndarray) -> np.ndarray:
        """Only ``twist_jacobian`` at q (with forward kinematics and joint Jacobians), as statics needs."""
        self.twist_jacobian = self.limb.kernel.twist_jacobian(kernel_array(q, "q", (self.limb.nq,)))
        return self.twist_jacobian


def closure_residual(limb: LimbModel, q: np.ndarray) -> np.ndarray:
    """The 12 loop-closure residuals at q: loop 1 then loop 2, each (linear, angular).

    Parameters
    ----------
    limb
        The model, with the robot plane at the trial's r1z.
    q
        (nq,) configuration, rad and m.

    Returns
    -------
    numpy.ndarray
        (12,) residuals: ``log6`` of each cut's relative placement, m and rad.
    """
    return limb.kernel.closure_residual(kernel_array(q, "q", (limb.nq,)))


def closure_jacobian(limb: LimbModel, q: np.ndarray) -> np.ndarray:
    """Exact Jacobian of [`closure_residual`][limbmodel.physics.closure.closure_residual] at q.

    Parameters
    ----------
    limb
        The model, with the robot plane at the trial's r1z.
    q
        (nq,) configuration, rad and m.

    Returns
    -------
    numpy.ndarray
        (12, nq): m or rad of residual per unit (rad, m) of each coordinate.
    """
    return limb.kernel.closure_jacobian(kernel_array(q, "q", (limb.nq,)))
