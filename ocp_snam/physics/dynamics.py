"""Port-Hamiltonian dynamics of the reduced Hamiltonian H(q, p) = 1/2 p^T M^-1 p + R(q; eta).

Symplectic Euler (eqs. impl:ph_euler_p, impl:ph_euler_q)::

    p+ = p - tau grad_q R(q) - tau Gamma(mu) M^-1 p + tau G u_f
    q+ = q + tau M^-1 p+

Dissipation and port act on the frame block (the centre c) only (eq. impl:block_selectors):
``Gamma(mu) = blkdiag(mu I_2, gamma_s)`` and ``G = [I_2; 0]``. ``gamma_s`` is the ring's intrinsic material
damping of the scale (tab:hyperparams), a fixed physical constant that the navigator does not adapt; set it
to 0 for the purely symplectic shape module of the paper. Leapfrog (Stormer-Verlet) is provided for the
conservative part (second order); with damping/port it applies them explicitly at both half kicks, each from the
momentum its kick starts at, which makes the damped step first order globally (the momentum's local error is
``-tau^2/4 D M^-1 (grad R + D M^-1 p - F)``; ``tests/unit/test_dynamics.py`` pins the formula and these orders).

The step functions are backend-generic: ``q, p`` may be numpy vectors or CasADi columns, and ``grad`` any
callable returning grad_q R on the same backend, so CasADi can differentiate the step map exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ocp_snam.physics.energy import Terms


@dataclass(frozen=True, eq=False)
class PortParams:
    """Non-conservative parts of one step: the damping diagonal ``Gamma`` (nq,) and the port force
    ``G u_f`` (nq,) (the frame's two entries carry ``u_f``, the rest are 0)."""

    damping: np.ndarray
    force: np.ndarray

    @classmethod
    def frame(cls, nq: int, mu: float, u_f=(0.0, 0.0), gamma_s=0.0) -> "PortParams":
        """``Gamma(mu) = blkdiag(mu I_2, gamma_s)`` and ``G u_f`` for a configuration whose first two entries
        are the frame (eq. impl:block_selectors); ``gamma_s`` (kg/s) a scalar or one entry per shape coordinate."""
        damp = np.zeros(nq)
        damp[2:] = gamma_s
        damp[:2] = mu
        force = np.zeros(nq)
        force[:2] = u_f
        return cls(damp, force)


def symplectic_euler(q, p, grad: Callable, m_inv, tau: float, port: PortParams | None = None):
    """One symplectic-Euler step; returns ``(q+, p+)``. ``m_inv`` is the diagonal of M^-1 (nq,)."""
    g = grad(q)
    if port is None:
        p_new = p - tau * g
    else:
        p_new = p - tau * (g + port.damping * m_inv * p - port.force)
    return q + tau * m_inv * p_new, p_new


def leapfrog(q, p, grad: Callable, m_inv, tau: float, port: PortParams | None = None, g0=None):
    """One Stormer-Verlet (kick-drift-kick) step; returns ``(q+, p+, grad at q+)``.

    ``g0`` is grad R(q) if the caller has it (saves one evaluation per step). With a port, damping and
    port force enter both half kicks explicitly, evaluated at the momentum the kick starts from."""
    g = grad(q) if g0 is None else g0
    if port is None:
        p_half = p - tau / 2 * g
        q_new = q + tau * m_inv * p_half
        g_new = grad(q_new)
        return q_new, p_half - tau / 2 * g_new, g_new
    p_half = p - tau / 2 * (g + port.damping * m_inv * p - port.force)
    q_new = q + tau * m_inv * p_half
    g_new = grad(q_new)
    return q_new, p_half - tau / 2 * (g_new + port.damping * m_inv * p_half - port.force), g_new


def integrator(name: str) -> Callable:
    """The step function called ``name``: ``"symplectic_euler"`` or ``"leapfrog"`` (``SimSettings.integrator``)."""
    fn = {"symplectic_euler": symplectic_euler, "leapfrog": leapfrog}.get(name)
    if fn is None:
        raise ValueError(f"unknown integrator {name!r}")
    return fn


def kinetic(p, m_inv) -> float:
    """``1/2 p^T M^-1 p`` (J) for a diagonal mass."""
    p = np.asarray(p, float)
    return 0.5 * float(p @ (m_inv * p))


def module_hamiltonians(model, q, p, terms: Terms) -> dict[str, float]:
    """The module Hamiltonians of eq. module_template_hamiltonian, evaluated from R's weighted terms.

    ``H_y`` (sensor) uses the full momentum, ``H_f`` (frame) the centre's, ``H_o`` (shape) the scale's::

        H_y = K(p) + E_sensor + B,   H_f = K_c(p_c) + beta E_goal + B,   H_o = K_s(p_s) + lambda E_obj + B
    """
    m_inv = 1.0 / model.mass
    p = np.asarray(p, float)
    k_c = 0.5 * float(p[:2] @ (m_inv[:2] * p[:2]))
    k_s = 0.5 * float(p[2:] @ (m_inv[2:] * p[2:]))      # 0 for a rigid robot (no shape block)
    bar = float(terms.barrier)
    return {
        "H": k_c + k_s + float(terms.total),
        "H_y": k_c + k_s + float(terms.sensor) + bar,
        "H_f": k_c + float(terms.goal) + bar,
        "H_o": k_s + float(terms.obj) + bar,
    }
