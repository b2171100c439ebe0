"""Regen-first torque distribution, Fig. 2 of the paper."""

from __future__ import annotations


def distribute(T_breq_nm: float, T_mavail_nm: float, T_hmax_nm: float) -> tuple[float, float]:
    """Split a braking-torque request into (T_mf, T_hf).

    The motor takes all of it while it can (T_breq <= T_mavail); beyond that the motor gives
    its full T_mavail and the hydraulic unit the rest. A negative request (the controller
    asking to push the wheel) brakes with nothing; the total is capped at what both can do.
    """
    T_br = min(max(T_breq_nm, 0.0), T_mavail_nm + T_hmax_nm)
    if T_br <= T_mavail_nm:
        return T_br, 0.0
    return T_mavail_nm, T_br - T_mavail_nm
