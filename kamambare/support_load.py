"""The optimiser's load for a support stage (the closed chain seen from its independent joints)."""

from __future__ import annotations

import numpy as np

from .closed_chain import SupportChain


class SupportLoad:
    """The optimiser's load for a support stage: the independent joints' share
    of the closed chain's minimum-norm torque distribution (4.13), with
    per-sample derivatives by central differences through the chain."""

    def __init__(self, chain: SupportChain) -> None:
        self.chain = chain
        self.joint_names = tuple(chain.independent)

    def torques(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray) -> np.ndarray:
        return self.chain.load(theta, dtheta, ddtheta, with_derivatives=False).tau

    def derivatives(self, theta: np.ndarray, dtheta: np.ndarray, ddtheta: np.ndarray):  # type: ignore[no-untyped-def]
        s = self.chain.load(theta, dtheta, ddtheta, with_derivatives=True)
        return s.dtau_dq, s.dtau_dv, s.dtau_da
