"""Chevron thermal actuator (CTA) of the ChevBot: temperature rise -> shuttle displacement -> force.

Equations (seed section 4.2.2):

* eq. 4-3: beam elongation ``dL = alpha L dT``;
* eq. 4-4 (corrected, decision D2): shuttle displacement
  ``d_T = sqrt((L + dL)^2 - L^2 cos^2(theta)) - L sin(theta)``;
* eq. 4-5 / Table III (decision D3): force ``F = k d_T``.

The geometric functions are plain vectorized numpy functions (:func:`elongation`,
:func:`displacement`, :func:`displacement_printed`, :func:`chevron_stiffness`) for reuse and tests.
"""

from __future__ import annotations

import numpy as np

from cosim import Block, Input, Output, Parameter

from .presets import TABLE_II, TABLE_III_CTA, cta_geometry

__all__ = ["CTA", "elongation", "displacement", "displacement_printed", "displacement_linear",
           "chevron_stiffness"]


def elongation(dT, alpha, L):
    """Thermal elongation of one beam, eq. 4-3: ``dL = alpha L dT`` (m)."""
    return np.asarray(alpha) * np.asarray(L) * np.asarray(dT)


def displacement(dL, L, theta):
    """Shuttle displacement of a chevron whose beams (length L, angle theta to the shuttle's normal
    plane) lengthen by dL, decision D2:

        d_T = sqrt((L + dL)^2 - L^2 cos^2 theta) - L sin theta

    (the beam ends keep their spacing ``L cos theta`` across the actuator; the apex moves). Evaluated
    in the cancellation-free form ``(2 L dL + dL^2) / (sqrt(...) + L sin theta)``. The radicand is
    clipped at 0 (a beam shortened below ``L cos theta`` has no straight-beam solution; it would
    need |dT| > (1 - cos theta)/alpha ~ 480 K of cooling, outside the model).
    """
    dL, L, theta = np.asarray(dL, float), np.asarray(L, float), np.asarray(theta, float)
    Ls = L * np.sin(theta)
    root = np.sqrt(np.maximum((L + dL) ** 2 - (L * np.cos(theta)) ** 2, 0.0))
    return (2.0 * L * dL + dL * dL) / (root + Ls)


def displacement_printed(dL, L, theta):
    """Eq. 4-4 exactly as printed, ``sqrt(L^2 + 2 L dL - L cos^2 theta) - L sin theta``: dimensionally
    inconsistent (``L cos^2 theta`` is a length, ``L^2`` an area), kept only to document decision D2 (it is not used
    by :class:`CTA`)."""
    dL, L, theta = np.asarray(dL, float), np.asarray(L, float), np.asarray(theta, float)
    return np.sqrt(L ** 2 + 2.0 * L * dL - L * np.cos(theta) ** 2) - L * np.sin(theta)


def displacement_linear(dT, alpha, L, theta):
    """Small-dT linearization of :func:`displacement`: ``d ~ alpha L dT / sin theta``."""
    return np.asarray(alpha) * np.asarray(L) * np.asarray(dT) / np.sin(np.asarray(theta))


def chevron_stiffness(N, A, E, theta, L):
    """Axial stiffness of the chevron, eq. 4-5: ``k = 2 N A E sin^2 theta / L`` (N/m). With Table II
    geometry (N = 12, A = 5 um x 20 um, E = 165 GPa, theta = 2.86 deg, L = 200.25 um) this is
    4.92e3 N/m, 7.6x the FEA value k_b = 645.578 N/m of Table III (decision D3)."""
    return 2.0 * np.asarray(N) * np.asarray(A) * np.asarray(E) * np.sin(np.asarray(theta)) ** 2 / np.asarray(L)


_G = cta_geometry()


class CTA(Block):
    """Chevron thermal actuator: input temperature rise ``dT`` (K), outputs shuttle displacement
    ``d`` (m), force ``F`` (N) and beam elongation ``dL`` (m). Static (no state; direct feed-through
    from ``dT``). Eqs. 4-3, 4-4 (corrected), 4-5.

    Decisions (docs/decisions.md):

    * decision D2 -- eq. 4-4 as printed is dimensionally wrong; this block uses the geometric relation
      ``d_T = sqrt((L+dL)^2 - L^2 cos^2 theta) - L sin theta`` (the printed form, read with ``L^2``
      and without the ``dL^2`` term, is its first-order approximation; :func:`displacement_printed`
      keeps the literal text for reference).
    * decision D3 -- force mapping ``F = k d_T``. ``stiffness="table"`` (default): ``k`` = Table III
      k_b = 645.578 N/m, consistent with the FEA shuttle displacement (10 uN -> ~0.015 um).
      ``stiffness="eq4-5"``: ``k = 2 N A E sin^2 theta / L`` from the Table II geometry (parameters
      N, A, E), which gives 4.92e3 N/m, 7.6x stiffer.

    Parameters default to Table II (alpha_Si, l_b, alpha_b = theta; N, W_b * tau_b, E_Si) and
    Table III (k_b). The force is the blocked force the actuator would exert at displacement d_T
    against a spring k; bodies downstream take it as their actuator force input ``F``.
    """

    alpha = Parameter(TABLE_II["alpha_Si"].value, unit="1/K", min=0.0, description="thermal expansion coefficient",
                      source="Table II alpha_Si")
    L = Parameter(TABLE_II["l_b"].value, unit="m", min=0.0, description="beam length", source="Table II l_b")
    theta = Parameter(TABLE_II["alpha_b"].value, unit="rad", min=0.0, max=np.pi / 2,
                      description="beam angle", source="Table II alpha_b")
    dT = Input(None, unit="K", description="actuator temperature rise above ambient")
    d = Output(unit="m", depends_on=("dT",), description="shuttle displacement d_T (eq. 4-4 corrected)")
    F = Output(unit="N", depends_on=("dT",), description="actuator force F = k d_T")
    dL = Output(unit="m", depends_on=("dT",), description="beam elongation (eq. 4-3)")

    def __init__(self, stiffness: str = "table"):
        if stiffness not in ("table", "eq4-5"):
            raise ValueError(f"CTA: stiffness must be 'table' or 'eq4-5', got {stiffness!r}")
        self.stiffness = stiffness
        if stiffness == "table":
            self.declare("k", Parameter(TABLE_III_CTA["k_b"].value, unit="N/m", min=0.0,
                                        description="actuator stiffness", source="Table III k_b"))
        else:
            self.declare("N", Parameter(_G["N"], unit="1", min=0.0, description="number of beams",
                                        source="Table II N"))
            self.declare("A", Parameter(_G["A"], unit="m^2", min=0.0, description="beam cross section W_b*tau_b",
                                        source="Table II W_b, tau_b"))
            self.declare("E", Parameter(_G["E"], unit="Pa", min=0.0, description="Young's modulus",
                                        source="Table II E_Si"))

    def stiffness_of(self, s):
        """The per-instance stiffness (N/m) used for ``F``."""
        if self.stiffness == "table":
            return s.k
        return chevron_stiffness(s.N, s.A, s.E, s.theta, s.L)

    def fused_kernel(self, s):
        """Compiled per-instance kernel for fused runs (:mod:`cosim.fuse`, :mod:`plants.fused_kernels`)."""
        from .fused_kernels import cta_kernel
        return cta_kernel(self, s)

    def output(self, s, t):
        dL = elongation(s.dT, s.alpha, s.L)
        d = displacement(dL, s.L, s.theta)
        s.dL = dL
        s.d = d
        s.F = self.stiffness_of(s) * d
