"""MFAILC: Hou's compact-form dynamic-linearisation model-free adaptive ILC, the paper's baseline.

The plant is read as Δy_k(t+1) = φ_k(t) Δu_k(t) between iterations (no uncertainty term). With
lead = 1 + s (see :mod:`controller.laws.state` for the time alignment), one update is

* φ̂_{k+1} = φ̂_k + η Δu_k (Δy_k - φ̂_k Δu_k) / (μ + Δu_k²), with Δu_k(t) = u_k(t) - u_{k-1}(t) and
  Δy_k = y_k - y_{k-1} read ``lead`` samples ahead, both zero at k = 1;
* reset φ̂_{k+1} = φ̂_1 where |φ̂_{k+1}| <= ε, |Δu_k| <= ε or (option ``sign_reset``) the sign of
  φ̂_{k+1} differs from φ̂_1's;
* u_{k+1} = u_k + ρ φ̂_{k+1} e_k / (λ + φ̂_{k+1}²), e_k = y_d - y_k read ``lead`` samples ahead;

element-wise over samples and joints, optionally with the zero-phase filter on u_{k+1} - u_k.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from controller.laws.alignment import IterationReader
from controller.laws.filters import update_filter
from controller.laws.parameters import MfailcParams, TiledGains, per_joint
from controller.laws.state import LawState, frozen_array, readonly

JOINT_GAINS = ("eta", "mu", "rho", "lam", "phi1", "eps")


class Mfailc:
    """MFAILC on signals of shape (T, n_joints).

    Parameters
    ----------
    params : the parameter set; gains may be per joint.
    n_joints : number of columns n of every signal.
    """

    name = "mfailc"

    def __init__(self, params: MfailcParams, n_joints: int) -> None:
        self.params = params
        self.n_joints = n_joints

        gains = {f: per_joint(getattr(params, f), n_joints, f) for f in JOINT_GAINS}
        self._phi1 = gains["phi1"]
        self._gains = TiledGains(gains)
        self._filter = update_filter(params.filter_cutoff, params.filter_order)
        self._reader = IterationReader(self.name, n_joints, params.shift, self._filter)

    def initial_state(self, u1: ArrayLike, y_d: ArrayLike) -> LawState:
        """The state holding u_1, with φ̂_1 = phi1.

        Parameters
        ----------
        u1 : array_like, shape (T, n)
        y_d : array_like, shape (T, n), ``y_d[t]`` is the desired output at sample t.
        """
        u, desired = self._reader.start(u1, y_d)
        zeros = frozen_array(np.zeros(u.shape))
        return LawState(
            law=self.name,
            k=1,
            u=frozen_array(u),
            y_d=frozen_array(desired),
            past_inputs=(),
            y_prev=None,
            phi=(frozen_array(np.broadcast_to(self._phi1, u.shape)),),
            psi=zeros,
            dd=zeros,
        )

    def update(self, state: LawState, y: ArrayLike) -> LawState:
        """The state holding u_{k+1}, from the outputs y_k of the iteration run with ``state.u``.

        Parameters
        ----------
        state : the state holding u_k, made by this law.
        y : array_like, shape (T, n), outputs measured in iteration k, ``y[t]`` at sample t.
        """
        signals = self._reader.read(state, y)
        y_k, e, du, dy = signals.y, signals.e, signals.du, signals.dy
        g = self._gains(y_k.shape[0])
        u, phi = state.u, state.phi[0]

        phi_next = phi + g["eta"] * du * (dy - phi * du) / (g["mu"] + du * du)
        reset = (np.abs(phi_next) <= g["eps"]) | (np.abs(du) <= g["eps"])
        if self.params.sign_reset:
            reset |= (phi_next > 0.0) != (g["phi1"] > 0.0)
        phi_next = np.where(reset, g["phi1"], phi_next)

        u_next = u + g["rho"] * phi_next * e / (g["lam"] + phi_next * phi_next)
        if self._filter is not None:
            u_next = u + self._filter(u_next - u)
        return LawState(
            law=self.name,
            k=state.k + 1,
            u=readonly(u_next),
            y_d=state.y_d,
            past_inputs=(u,),
            y_prev=frozen_array(y_k),
            phi=(readonly(phi_next),),
            psi=state.psi,
            dd=state.dd,
        )
