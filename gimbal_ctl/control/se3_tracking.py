"""Pose tracking on SE(3) for the landmark problem, paper sections 7.2-7.3: eqs. (85), (87)-(88) in verified form.

Conventions (eqs. 67-69, 80, 86): the vehicle ``M = [[R, p], [0, 1]]`` has body velocities ``(wb, vb)``,
``M_dot = M [[S(wb), vb], [0, 0]]``; the desired pose ``Md`` has ``(wd, vd)`` likewise; the error
``Me = M^-1 M0 Md = [[Re, pe], [0, 1]]`` obeys ``Me_dot = Me [[S(we), ve], [0, 0]]`` (eq. 85) with
``we = wd - Re^T wb`` and ``ve = vd - Re^T vb - Re^T S(wb) pe`` (derivation: ``Me^-1 Me_dot = Xd -
Me^-1 Xb Me`` and ``Me^-1 [[S(wb), vb], [0, 0]] Me = [[S(Re^T wb), Re^T (S(wb) pe + vb)], [0, 0]]``).
The error inputs of the controller, ``xi = [we; ve]``, are realised by (85) solved for the body velocities:
``wb = Re (wd - we)``, ``vb = Re (vd - ve) - S(wb) pe``.

Dynamic vehicle (86), reading of erratum E6: ``wb_dot = -J^-1 S(wb) J wb + n`` (n = J^-1 tau, an angular
acceleration) and ``vb_dot = -S(wb) vb + f`` (f a specific force, body frame). Then (errata E4, E5)::

    we_dot = wd_dot + S(wd) Re^T wb + Re^T J^-1 S(wb) J wb - Re^T n                                (87)
    ve_dot = vd_dot + Re^T S(wb)(vb - Re vd) + S(wd) Re^T (vb + S(wb) pe)
             - Re^T S(pe) J^-1 S(wb) J wb + Re^T S(pe) n - Re^T f                                   (88)

so with ``(a_w, a_v)`` the right-hand sides at ``n = f = 0``, the commanded ``(u_w, u_v) = xi_dot`` is realised
by ``n = Re (a_w - u_w)`` and ``f = Re (a_v - u_v) + S(pe) n``. Leading batch dimensions are accepted.
"""

from __future__ import annotations

import numpy as np

from .batched import cross, matvec, rmatvec


def error_velocity(Me: np.ndarray, wb: np.ndarray, vb: np.ndarray, wd: np.ndarray, vd: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``(we, ve)`` of eq. (85): ``we = wd - Re^T wb``, ``ve = vd - Re^T vb - Re^T S(wb) pe``."""
    Re, pe = Me[..., :3, :3], Me[..., :3, 3]
    return wd - rmatvec(Re, wb), vd - rmatvec(Re, vb + cross(wb, pe))


def body_velocity(Me: np.ndarray, we: np.ndarray, ve: np.ndarray, wd: np.ndarray, vd: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``(wb, vb)`` that realise the error inputs ``(we, ve)``: eq. (85) solved, ``wb = Re (wd - we)``,
    ``vb = Re (vd - ve) - S(wb) pe``."""
    Re, pe = Me[..., :3, :3], Me[..., :3, 3]
    wb = matvec(Re, wd - we)
    return wb, matvec(Re, vd - ve) - cross(wb, pe)


def gyroscopic(J: np.ndarray, wb: np.ndarray) -> np.ndarray:
    """``J^-1 S(wb) J wb``, the term of (86)-(88) (``wb_dot = -gyroscopic + n``)."""
    J = np.asarray(J, dtype=float)
    return np.linalg.solve(J, cross(wb, matvec(J, wb))[..., None])[..., 0]


def error_acceleration_drift(Me: np.ndarray, wb: np.ndarray, vb: np.ndarray, wd: np.ndarray, vd: np.ndarray,
                             wd_dot: np.ndarray, vd_dot: np.ndarray, J: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray]:
    """``(a_w, a_v)``: the right-hand sides of (87) and (88) (verified forms, E4 and E5) at ``n = f = 0``."""
    Re, pe = Me[..., :3, :3], Me[..., :3, 3]
    g = gyroscopic(J, wb)
    Rt_wb = rmatvec(Re, wb)
    a_w = wd_dot + cross(wd, Rt_wb) + rmatvec(Re, g)
    a_v = (vd_dot + rmatvec(Re, cross(wb, vb - matvec(Re, vd))) + cross(wd, rmatvec(Re, vb + cross(wb, pe)))
           - rmatvec(Re, cross(pe, g)))
    return a_w, a_v


def body_acceleration(Me: np.ndarray, a_w: np.ndarray, a_v: np.ndarray, u_w: np.ndarray, u_v: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """``(n, f)`` that make ``(we_dot, ve_dot) = (u_w, u_v)`` in (87)-(88): ``n = Re (a_w - u_w)``,
    ``f = Re (a_v - u_v) + S(pe) n``."""
    Re, pe = Me[..., :3, :3], Me[..., :3, 3]
    n = matvec(Re, a_w - u_w)
    return n, matvec(Re, a_v - u_v) + cross(pe, n)
