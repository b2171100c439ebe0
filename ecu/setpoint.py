"""Adaptive slip set-point: find and hold the peak of whatever road the tyre is on.

The paper holds slip at a fixed 0.2, the peak of its own road only (docs/paper-notes.md: the peak is
near 0.17 on dry asphalt, 0.11 wet, 0.05 snow, 0.02 ice, and moves with speed). This ECU
identifies the road from its own estimates while it brakes: each step gives a sample of the
friction curve, slip lam (from omega_hat, V_hat) against mu_obs = F_x / (m_hat g): F_x from
the wheel equation (4) over the cycles between two wheel-speed samples, with the brake torque's
mean over those cycles (ecu.core), and m_hat the nominal mass of (18), not the learnt one. The
curve family is eq (5) itself,

    mu(lam) = (C1 (1 - exp(-C2 lam)) - C3 lam) exp(-C4 lam V),

with C4 the paper's. For a fixed C2 the curve is *linear* in (C1, C3), so for every C2 on a
log-spaced grid an exponentially forgetting least-squares fit of (C1, C3) costs a 2x2 solve;
the C2 with the smallest residual wins, and the set-point is the peak of that curve at the
present speed. Where the samples cannot tell several C2 apart (residuals within ``flat_chi2``
noise variances of the best: a flat road, ice or snow past its peak, whose curves fit with
peaks anywhere from 0.02 to 0.1) the set-point is the slip whose worst share of its own peak
over all of those curves is largest (max-min), not the peak of the one the noise favoured.
A mass error scales mu_obs but not the curve's shape, so the peak's slip does not depend on
it. Forgetting (tau 0.3 s) lets the fit follow a road that changes mid-stop; a
small dither of the set-point (+-8 % of it, 5 Hz) keeps samples on both sides of the peak, so
the curvature stays observable while the slip is held there. Until the fit has enough spread
in slip, the set-point is ``lam_init``.

A road that changes: while samples miss the fitted curve the set-point holds (neither the old
fit nor a slope over two roads' samples is the new road's); after ``change_steps`` misses the
fit restarts with a wide dither (the probe), and the local slope climbs a steep side fast
(``esc_up_probe``: a grippy road reached at low slip is climbed in about 0.15 s). A new road
that grips well beyond the old one's peak (``grip_ratio``: snow to asphalt) starts the search
at ``lam_grip`` = 0.1 at once, which gives at least 0.93 of the peak force on every preset at
any speed: climbing from snow's 0.03 cost 0.1 s of weak braking (1.08 x on a snow-to-dry stop
from 8 m/s). The fitted
curve may not fall below zero at lock (C3 <= C1): such a curve fits samples of two roads at
once and would hide the change.

Pure: (state, sample, params) -> state, like every other part of the core.
"""

from __future__ import annotations

import math
from dataclasses import field
from typing import Final

import numpy as np

from abs_common.records import record

C2_GRID = tuple(float(c) for c in np.geomspace(6.0, 600.0, 40))


@record
class PeakParams:
    tau_forget_s: float = 0.3          # memory of the fit: a changed road is followed in ~this
    lam_init: float = 0.2              # before the fit is trusted: the paper's value
    lam_min: float = 0.015
    lam_max: float = 0.25
    # below V_low, lam_min_low: slip and force samples get noisy there, and every road's curve
    # is flat beyond its peak (the speed term e^(-C4 lam V) vanishes; ice peaks near 0.02 and
    # gives 99.7 % of it at 0.05 at 3 m/s), so a set-point that wandered low cannot let the
    # car crawl to a stop on a wheel that barely brakes
    V_low_mps: float = 3.0
    lam_min_low: float = 0.05
    tau_filter_s: float = 0.02         # the set-point follows the fitted peak through this
    dither: float = 0.03               # relative amplitude of the excitation
    dither_hz: float = 5.0
    min_spread: float = 0.004          # slip standard deviation the fit needs
    min_weight: float = 10.0           # samples (forgotten-weighted) the fit needs
    V_min_mps: float = 1.0             # below this, slip and force are too noisy to fit
    refit_every: int = 5               # steps between peak searches (10 ms at Ts = 2 ms)
    fit_spread: float = 0.015          # slip spread above which the curve fit decides alone
    tau_esc_s: float = 0.15            # memory of the local slope estimate
    esc_rate: float = 4.0              # 1/s: d ln(lam)/dt per unit relative slope
    esc_z: float = 2.0                 # a slope counts when this many standard errors from 0
    esc_up: float = 3.0                # the relative slope is clipped to [-esc_down, esc_up]:
    esc_down: float = 1.0              # climbing a steep side fast (low slip on a grippy road)
    esc_up_probe: float = 10.0         # ... and while probing a road that just changed
    change_residual: float = 0.15      # the road changed: the fitted curve misses by this share
    change_steps: int = 10             # ... for this many samples in a row
    probe_s: float = 0.15              # then this long of a wide dither, to see the new curve
    probe_dither: float = 0.5
    # a change to a road that grips well beyond the old one's peak (snow to asphalt): the slip
    # that held the old peak is far below the new one; start the search at lam_grip, which
    # gives >= 0.93 of the peak force on every preset at any speed (0.95 where the peak mu > 0.3)
    grip_ratio: float = 1.3
    lam_grip: float = 0.1
    c3_max_ratio: float = 1.0          # the fitted curve's C3 <= this C1 (see _fit)
    flat_chi2: float = 4.0             # curves within this many noise variances of the best fit
    C2_grid: tuple[float, ...] = field(default=C2_GRID)


@record
class PeakState:
    # the sums per C2 (one element each): sum a a, sum a b, sum a y; a = 1-exp(-C2 lam), b = -lam
    S: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]
    Syy: float
    W: float               # forgotten sample weight
    S_lam: float
    S_lam2: float
    lam_fit: float         # peak slip of the best curve at the last fit
    lam_ref: float         # the set-point, filtered
    C: tuple[float, float, float] = (0.0, 0.0, 0.0)   # (C1, C2, C3) of the best curve
    k: int = 0
    E: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)   # slope sums: W, l, ll, y, ly, yy
    lam_base: float = 0.0  # the peak estimate the filter follows
    misses: int = 0        # consecutive samples the fitted curve missed
    probe: int = 0         # steps of wide dither left (after a road change)
    S_bb: float = 0.0      # sum b b and sum b y: the same for every C2
    S_by: float = 0.0
    pending: tuple[tuple[float, float], ...] = ()   # samples (lam, y) not yet in S


_LAM_GRID: Final = np.geomspace(0.008, 0.3, 91)      # slips the robust set-point is chosen from (4 % apart)

_GRIDS: Final[dict[int, tuple[tuple[float, ...], tuple[float, ...], list[list[float]]]]] = {}


def _grid(C2_grid: tuple[float, ...]) -> tuple[tuple[float, ...], tuple[float, ...], list[list[float]]]:
    """(the grid, -C2 of each, e^(-C2 lam) for every slip of the set-point's grid (rows)
    and every C2 (columns)), made once per grid (not on every step of the ECU; a cache keyed
    by the tuple would hash its 40 floats on every call). The table is numpy's exp of the
    products, so a fit reading it has the bits of one computing them as arrays."""
    hit = _GRIDS.get(id(C2_grid))
    if hit is None or hit[0] is not C2_grid:
        if len(_GRIDS) > 8:
            _GRIDS.clear()
        neg = -np.asarray(C2_grid)
        hit = _GRIDS[id(C2_grid)] = (C2_grid, tuple(float(c) for c in neg),
                                     np.exp(np.multiply.outer(_LAM_GRID, neg)).tolist())
    return hit


def _no_sums(C2_grid: tuple[float, ...]) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    zeros = (0.0,) * len(C2_grid)
    return zeros, zeros, zeros


def initial(p: PeakParams) -> PeakState:
    return PeakState(_no_sums(p.C2_grid), 0.0, 0.0, 0.0, 0.0, p.lam_init, p.lam_init,
                     lam_base=p.lam_init)


def local_slope(E: tuple[float, ...], C4V: float, z: float) -> float | None:
    """The relative slope (d mu/d lam) / mu of the actual curve (speed term included) at the
    recent samples' mean slip, or None unless it is ``z`` standard errors from zero."""
    W, l, ll, y, ly, yy = E
    if W < 10.0:
        return None
    lm, ym = l / W, y / W
    var_l = ll / W - lm * lm
    if var_l <= 1e-10 or ym <= 0.0:
        return None
    b = (ly / W - lm * ym) / var_l                      # static slope
    resid = max(yy / W - ym * ym - b * b * var_l, 0.0)
    se = math.sqrt(resid / (W * var_l))
    slope = b - C4V * ym                                # e^(-C4 V lam) factor differentiated
    if abs(slope) < z * se:
        return None
    return slope / ym


def curve(C1: float, C2: float, C3: float, C4V: float, lam: float) -> float:
    """Eq (5) at slip ``lam``, with C4V = C4 V (0: the curve with the speed term divided out)."""
    return (C1 * (1.0 - math.exp(-C2 * lam)) - C3 * lam) * math.exp(-C4V * lam)


def peak_of(C1: float, C2: float, C3: float, C4V: float, lo: float = 0.003, hi: float = 0.5) -> float:
    """The slip where (C1 (1 - e^-C2 lam) - C3 lam) e^(-C4V lam) peaks: its derivative
    C1 C2 e^-C2 lam - C3 - C4V (C1 (1 - e^-C2 lam) - C3 lam) falls through zero once; bisection."""
    def slope(lam: float) -> float:
        e = math.exp(-C2 * lam)
        return C1 * C2 * e - C3 - C4V * (C1 * (1.0 - e) - C3 * lam)
    if slope(hi) > 0.0:
        return hi
    if slope(lo) < 0.0:
        return lo
    for _ in range(24):              # to 3e-8 of slip
        mid = 0.5 * (lo + hi)
        if slope(mid) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _fit(s: PeakState, p: PeakParams, C4V: float) -> tuple[float, tuple[float, float, float]] | None:
    """The best curve of the grid and its peak slip, or None while the data cannot tell.

    Element by element over the C2 grid (40 curves), in the order and with the operations of
    the array form it was first written in (numpy's where, maximum, argmin: NaN first), so
    it gives the same bits; ``tests/test_ecu_core.py`` holds the two equal."""
    if s.W < p.min_weight:
        return None
    mean = s.S_lam / s.W
    if s.S_lam2 / s.W - mean * mean < p.min_spread ** 2:
        return None
    aa_g, ab_g, ay_g = s.S
    bb, by, Syy = s.S_bb, s.S_by, s.Syy
    r = p.c3_max_ratio
    inf = math.inf
    C1s: list[float] = []
    C3s: list[float] = []
    resid: list[float] = []
    for g in range(len(aa_g)):
        aa, ab, ay = aa_g[g], ab_g[g], ay_g[g]
        det = aa * bb - ab * ab
        safe = det if abs(det) > 1e-12 else inf
        C1 = (bb * ay - ab * by) / safe
        C3 = (aa * by - ab * ay) / safe
        if C3 < 0.0:                        # the curve may not rise for ever: C3 >= 0
            C1 = ay / _maximum(aa, 1e-12)
            C3 = 0.0
        # ... nor fall below zero: a locked tyre still brakes, mu(1) = C1 (1 - e^-C2) - C3 >= 0,
        # so C3 <= r C1 with r = 1 (the presets have C3 <= 0.51 C1). A curve that falls that
        # steeply fits samples of two roads at once (a change during a probe: high grip at low
        # slip, low grip at high slip) and would hide the change.
        if C3 > r * C1:
            C1 = (ay + r * by) / _maximum(aa + 2.0 * r * ab + r * r * bb, 1e-12)
            C3 = r * C1
        e = Syy - 2.0 * (C1 * ay + C3 * by) + (C1 * C1 * aa + 2.0 * C1 * C3 * ab + C3 * C3 * bb)
        C1s.append(C1)
        C3s.append(C3)
        resid.append(e if C1 > 0.0 else inf)
    j = _argmin(resid)
    best = resid[j]
    if not math.isfinite(best):
        return None
    C = (C1s[j], p.C2_grid[j], C3s[j])
    # curves the samples cannot tell from the best (a residual within flat_chi2 noise
    # variances of it): on a flat road (ice, snow past its peak) many C2 fit, with peaks
    # from 0.02 to 0.1 and beyond. The set-point is then the slip whose worst share of its
    # peak over all of them is largest, not the peak of whichever fitted best by chance
    tol = best + p.flat_chi2 * max(best, 0.0) / max(s.W - 3.0, 1.0)
    near = [g for g in range(len(resid)) if resid[g] <= tol]
    if len(near) < 2:
        return peak_of(C[0], C[1], C[2], C4V), C
    # eq (5) for every near curve over the slip grid: mu[i][n], its peak over i per curve,
    # then each slip's worst share of a curve's peak
    table = _grid(p.C2_grid)[2]
    mu: list[list[float]] = []
    peak: list[float] = []
    for i in range(len(_LAM)):
        lam = _LAM[i]
        speed = math.exp(-C4V * lam)
        row_e = table[i]
        row = [(C1s[g] * (1.0 - row_e[g]) - C3s[g] * lam) * speed for g in near]
        mu.append(row)
        peak = row if i == 0 else [_maximum(a, b) for a, b in zip(peak, row)]
    floor = [_maximum(m, 1e-12) for m in peak]
    share: list[float] = []
    for row in mu:
        worst = row[0] / floor[0]
        for n in range(1, len(row)):
            worst = _minimum(worst, row[n] / floor[n])
        share.append(worst)
    return _LAM[_argmax(share)], C


def _maximum(a: float, b: float) -> float:
    """numpy.maximum of two floats: NaN if either is."""
    return a if a != a or a >= b else b


def _minimum(a: float, b: float) -> float:
    return a if a != a or a <= b else b


def _argmin(values: list[float]) -> int:
    """numpy.argmin: the first NaN, else the first smallest."""
    j, best = 0, values[0]
    if best != best:
        return 0
    for i in range(1, len(values)):
        v = values[i]
        if v != v:
            return i
        if v < best:
            j, best = i, v
    return j


def _argmax(values: list[float]) -> int:
    """numpy.argmax: the first NaN, else the first largest (negating is exact)."""
    return _argmin([-v for v in values])


_LAM: Final[tuple[float, ...]] = tuple(float(x) for x in _LAM_GRID)


def _absorb(S: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]], S_bb: float, S_by: float,
            samples: tuple[tuple[float, float], ...], beta: float, C2_grid: tuple[float, ...]
            ) -> tuple[tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]], float, float]:
    """The forgetting sums after ``samples`` (oldest first), each forgetting by ``beta``:
    S_n = beta^n S + sum_j beta^(n-1-j) [a_j a_j, a_j b_j, a_j y_j], b = -lam, the sum over j
    taken oldest first, for each C2 in turn. Once per fit instead of once per step (the same
    sums, to rounding). Plain float arithmetic and libm's exp: the same bits on any machine
    (numpy's dot products went through the BLAS kernel of the CPU, its exp through SIMD code
    chosen per CPU)."""
    n = len(samples)
    w = [1.0] * n                       # beta^(n-1-j), by repeated products
    for j in range(n - 2, -1, -1):
        w[j] = w[j + 1] * beta
    decay = w[0] * beta if n else 1.0   # beta^n
    lams = [sample[0] for sample in samples]
    wbs = [-w[j] * lams[j] for j in range(n)]
    wys = [w[j] * samples[j][1] for j in range(n)]
    neg = _grid(C2_grid)[1]
    S_aa, S_ab, S_ay = S
    aa: list[float] = []
    ab: list[float] = []
    ay: list[float] = []
    for g in range(len(neg)):
        c = neg[g]
        s_aa = s_ab = s_ay = 0.0
        for j in range(n):
            a = 1.0 - math.exp(lams[j] * c)
            s_aa += w[j] * a * a
            s_ab += wbs[j] * a
            s_ay += wys[j] * a
        aa.append(decay * S_aa[g] + s_aa)
        ab.append(decay * S_ab[g] + s_ab)
        ay.append(decay * S_ay[g] + s_ay)
    s_bb = s_by = 0.0
    for j in range(n):
        s_bb += wbs[j] * -lams[j]
        s_by += wbs[j] * samples[j][1]
    return (tuple(aa), tuple(ab), tuple(ay)), decay * S_bb + s_bb, decay * S_by + s_by


def step(s: PeakState, lam: float, mu_obs: float, V_mps: float, sample_ok: bool,
         p: PeakParams, C4: float, Ts_s: float) -> PeakState:
    """One sample of the friction curve (``sample_ok``: the estimates are usable), one step
    of the set-point."""
    S, Syy, W, S_lam, S_lam2, E = s.S, s.Syy, s.W, s.S_lam, s.S_lam2, s.E
    S_bb, S_by, pending = s.S_bb, s.S_by, s.pending
    misses, probe = s.misses, max(s.probe - 1, 0)
    missed = False             # this step's sample is off the fitted curve
    if sample_ok and V_mps > p.V_min_mps and 0.002 < lam < 0.8 and mu_obs > 0.0:
        beta = math.exp(-Ts_s / p.tau_forget_s)
        y = mu_obs * math.exp(C4 * lam * V_mps)       # the speed term divided out
        C1, C2, C3 = s.C
        if C1 > 0.0:                                  # does the road still fit the curve?
            fit_y = curve(C1, C2, C3, 0.0, lam)
            misses = misses + 1 if abs(y - fit_y) > p.change_residual * max(fit_y, 1e-3) else 0
            missed = misses > 0
        if misses >= p.change_steps:                  # a new road: forget the old, look around
            S, Syy, W, S_lam, S_lam2, S_bb, S_by = _no_sums(p.C2_grid), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            E, misses, probe, pending = (0.0,) * 6, 0, round(p.probe_s / Ts_s), ()
            grippier = y > p.grip_ratio * curve(C1, C2, C3, 0.0, peak_of(C1, C2, C3, 0.0))
            s = PeakState(S=S, Syy=Syy, W=W, S_lam=S_lam, S_lam2=S_lam2, lam_fit=s.lam_fit,
                          lam_ref=s.lam_ref, C=(0.0, 0.0, 0.0), k=s.k, E=E,
                          lam_base=max(s.lam_base, p.lam_grip) if grippier else s.lam_base,
                          misses=0, probe=probe)
        pending += ((lam, y),)       # into S (per C2) at the next fit, all at once: same sums
        Syy, W = beta * Syy + y * y, beta * W + 1.0
        S_lam, S_lam2 = beta * S_lam + lam, beta * S_lam2 + lam * lam
        e = math.exp(-Ts_s / p.tau_esc_s)
        W_e, l_e, ll_e, y_e, ly_e, yy_e = E
        E = (e * W_e + 1.0, e * l_e + lam, e * ll_e + lam * lam, e * y_e + y, e * ly_e + lam * y,
             e * yy_e + y * y)
    lam_fit, C = s.lam_fit, s.C
    C4V = C4 * max(V_mps, 0.0)
    if s.k % p.refit_every == 0:
        if pending:
            S, S_bb, S_by = _absorb(S, S_bb, S_by, pending, math.exp(-Ts_s / p.tau_forget_s), p.C2_grid)
            pending = ()
        fitted = _fit(PeakState(S=S, Syy=Syy, W=W, S_lam=S_lam, S_lam2=S_lam2, lam_fit=lam_fit,
                                lam_ref=s.lam_ref, C=C, S_bb=S_bb, S_by=S_by), p, C4V)
        if fitted is not None:
            lam_fit, C = fitted
    # where the samples spread widely (onset, a road change) the curve fit knows the peak;
    # held near it, the curvature is not observable and the local slope leads (extremum
    # seeking: climb the measured curve until its slope is zero)
    spread = math.sqrt(max(S_lam2 / W - (S_lam / W) ** 2, 0.0)) if W > 0 else 0.0
    base = s.lam_base
    if missed:
        pass        # the curve stopped fitting: neither the old fit nor the slope is the road's
    elif spread > p.fit_spread and s.k % p.refit_every == 0:     # a fit ran this step
        base = lam_fit
    else:
        g = local_slope(E, C4V, p.esc_z)
        if g is not None:
            base *= math.exp(Ts_s * p.esc_rate * min(max(g, -p.esc_down), p.esc_up_probe if probe else p.esc_up))
    base = min(max(base, p.lam_min if V_mps > p.V_low_mps else p.lam_min_low), p.lam_max)
    gain = 1.0 - math.exp(-Ts_s / p.tau_filter_s)
    lam_ref = s.lam_ref + gain * (base - s.lam_ref)
    return PeakState(S=S, Syy=Syy, W=W, S_lam=S_lam, S_lam2=S_lam2, lam_fit=lam_fit, lam_ref=lam_ref,
                     C=C, k=s.k + 1, E=E, lam_base=base, misses=misses, probe=probe, S_bb=S_bb,
                     S_by=S_by, pending=pending)


def command(s: PeakState, p: PeakParams, Ts_s: float) -> float:
    """The set-point the SMC holds this step: the filtered peak with the excitation dither."""
    amplitude = p.probe_dither if s.probe else p.dither
    return s.lam_ref * (1.0 + amplitude * math.sin(2.0 * math.pi * p.dither_hz * s.k * Ts_s))
