"""Loop-closure residual, its exact Jacobian, and the displacement analysis.

The closure residual stacks FrameAnchor's ``log6(c1Mc2)`` of loop 1 (robot plane)
and loop 2 (radioulnar joint): 12 numbers, m for the linear parts and rad for the
angular ones. FrameAnchor's ``jacobian()`` is the relative-twist Jacobian; the
derivative of the residual is ``Jlog6(c1Mc2) · Ad(c2Mc1) · J_twist``, computed here.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from limbmodel.model.limb import LimbModel


class ClosureEvaluator:
    """Evaluates the 12 closure equations and their Jacobians, reusing one Pinocchio Data.

    :meth:`evaluate` fills ``residual`` (12,) at q and, with ``with_jacobian``, also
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
        self._rows = [(slice(6 * k, 6 * k + 6), c.model, c.data) for k, c in enumerate(limb.closures)]

    def evaluate(self, q: np.ndarray, with_jacobian: bool = False) -> np.ndarray:
        """Compute the closure residual (m, rad) at q and, optionally, both Jacobians."""
        model, data = self.limb.model, self.limb.data
        if with_jacobian:
            pin.computeJointJacobians(model, data, q)
        else:
            pin.forwardKinematics(model, data, q)
        for rows, cm, cd in self._rows:
            cm.calc(model, data, cd)  # calc() first: the error and c1Mc2 are read from its data
            self.residual[rows] = cd.constraint_position_error
            if with_jacobian:
                jt = cm.jacobian(model, data, cd)
                self.twist_jacobian[rows] = jt
                c1Mc2 = cd.c1Mc2
                self.jacobian[rows] = pin.Jlog6(c1Mc2) @ (c1Mc2.inverse().action @ jt)
        return self.residual

    def twist_jacobian_at(self, q: np.ndarray) -> np.ndarray:
        """Only ``twist_jacobian`` at q (with forward kinematics and joint Jacobians), as statics needs."""
        model, data = self.limb.model, self.limb.data
        pin.computeJointJacobians(model, data, q)
        for rows, cm, cd in self._rows:
            cm.calc(model, data, cd)
            self.twist_jacobian[rows] = cm.jacobian(model, data, cd)
        return self.twist_jacobian


def closure_residual(limb: LimbModel, q: np.ndarray) -> np.ndarray:
    """The 12 loop-closure residuals at q: loop 1 then loop 2, each (linear m, angular rad)."""
    return ClosureEvaluator(limb).evaluate(q).copy()


def closure_jacobian(limb: LimbModel, q: np.ndarray) -> np.ndarray:
    """Exact Jacobian (12, nq) of :func:`closure_residual` at q, m/rad per unit of each coordinate."""
    ev = ClosureEvaluator(limb)
    ev.evaluate(q, with_jacobian=True)
    return ev.jacobian.copy()
