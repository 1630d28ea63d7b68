"""The plant integrator: one inertia with friction, advanced over one sample.

``J dv/dt = Km u - F - tau_d(t, x, v)``, ``dx/dt = v`` (spec ``model.md``), with
``u`` held over the sample (zero-order hold).

The LuGre plant is stiff: with Table 3-1 the bristle rate
``sigma0 |v| / g(v)`` reaches 1e6 1/s and the presliding mode
``sqrt(sigma0/J)`` 3.6e3 rad/s, so explicit Euler at 1 kHz diverges (thesis
§4.5). The default ``exact`` integrator splits the sample into sub-steps; on
each it freezes the bristle rate ``alpha = sigma0 |v| / g(v)`` (predictor,
then corrector at the mean ``|v|`` of the sub-step) and solves the resulting
*linear* system in ``(v, z)`` exactly with a 2x2 matrix exponential:

    dv/dt = (T - (sigma1 + sigma2) v - (sigma0 - sigma1 alpha) z) / J
    dz/dt = v - alpha z

Both eigenvalues have negative real parts for any positive parameters
(trace < 0, det = (sigma2 alpha + sigma0)/J > 0), so the update is stable at
any step size. ``z`` is kept inside the invariant set ``|z| <= Fs/sigma0``.

Sub-steps are spent only where needed (``plant.substep_tol > 0``, the default): each
sample is first tried as one exponential Rosenbrock step (the linearisation with the
full Jacobian, exact at the bristle's fixed point, :func:`_lugre_rosenbrock`), its local
error estimated by step doubling (:func:`_lugre_sample`); where the estimate exceeds
the tolerance, the velocity changes sign, or ``z`` would leave the bound (reversals,
breakaway), the sample takes the ``plant.substeps`` frozen-``alpha`` sub-steps above.
``substep_tol = 0`` is the fixed scheme alone.

The static models (Coulomb, viscous, stiction, Stribeck) are integrated
exactly between velocity zero crossings (linear in ``v`` with the level
frozen per sub-step), with a stick phase while ``|T| <= Fs`` (Karnopp-like).

``euler`` is the naive forward-Euler integration, kept to show the failure.
"""

from __future__ import annotations

import math

import numba as nb
from numba import types

from fcls_cli.model.friction import (
    DRIFT_HEATING,
    DRIFT_RAMP,
    INTEG_EULER,
    MODEL_COULOMB,
    MODEL_LUGRE,
    P_DRIFT_AMT,
    P_DRIFT_KIND,
    P_DRIFT_TAU,
    P_FS_N,
    P_FS_P,
    P_INTEG,
    P_J,
    P_KM,
    P_MODEL,
    P_NSUB,
    P_S0,
    P_S1,
    P_TOL,
    breakaway_level,
    direction_params,
    sliding_level,
    stribeck_g,
)

# Load torque kernels: tau_d = load(params, t, x, v), N m.
LOAD_SIG = types.float64(types.float64[:], types.float64, types.float64, types.float64)
LOAD_FT = types.FunctionType(LOAD_SIG)

# Built-in load parameter layout.
L_CONST, L_SPRING_K, L_SPRING_X0, L_SPRING_RATE, L_RIPPLE_AMP, L_RIPPLE_FREQ, L_RIPPLE_PHASE = (
    0, 1, 2, 3, 4, 5, 6,
)
N_LOAD = 7


@nb.njit(LOAD_SIG, cache=True)
def builtin_load(lp, t, x, v):
    """Gravity/load, a spring with a moving end, and motor torque ripple (N m).

    ``tau_d = c + k (x - x0 - rate t) + A sin(2 pi f x + phi)``
    """
    tau = lp[L_CONST] + lp[L_SPRING_K] * (x - lp[L_SPRING_X0] - lp[L_SPRING_RATE] * t)
    if lp[L_RIPPLE_AMP] != 0.0:
        phase = 2.0 * math.pi * lp[L_RIPPLE_FREQ] * x + lp[L_RIPPLE_PHASE]
        tau += lp[L_RIPPLE_AMP] * math.sin(phase)
    return tau


@nb.njit(cache=True)
def drift_scale(p, t):
    """Friction level multiplier ``1 + drift(t)`` applied to Fc and Fs (model.md)."""
    kind = int(p[P_DRIFT_KIND])
    if kind == DRIFT_RAMP:
        tau = p[P_DRIFT_TAU]
        frac = 1.0 if tau <= 0.0 else min(t / tau, 1.0)
        return 1.0 + p[P_DRIFT_AMT] * frac
    if kind == DRIFT_HEATING:
        return 1.0 + p[P_DRIFT_AMT] * (1.0 - math.exp(-t / p[P_DRIFT_TAU]))
    return 1.0


@nb.njit(cache=True)
def _expm2(a11, a12, a21, a22, h):
    """Matrix exponential of the 2x2 matrix ``A h`` in closed form."""
    m = 0.5 * (a11 + a22)
    det = a11 * a22 - a12 * a21
    disc = m * m - det
    if disc > 0.0:
        q = math.sqrt(disc)
        qh = q * h
        if qh > 1e-4:
            l1 = m + q
            l2 = m - q
            e1 = math.exp(l1 * h)
            e2 = math.exp(l2 * h)
            c = 1.0 / (l1 - l2)
            # E = (e1 (A - l2 I) - e2 (A - l1 I)) / (l1 - l2)
            d = c * (e1 - e2)
            return (c * (e1 * (a11 - l2) - e2 * (a11 - l1)), d * a12, d * a21,
                    c * (e1 * (a22 - l2) - e2 * (a22 - l1)))
        em = math.exp(m * h)
        ch = math.cosh(qh)
        sh = h * (1.0 + qh * qh / 6.0)  # sinh(q h) / q
    else:
        w = math.sqrt(-disc)
        wh = w * h
        em = math.exp(m * h)
        ch = math.cos(wh)
        sh = math.sin(wh) / w if wh > 1e-8 else h * (1.0 - wh * wh / 6.0)
    # E = e^{m h} [cosh I + sinh/q (A - m I)]
    return (em * (ch + sh * (a11 - m)), em * sh * a12, em * sh * a21, em * (ch + sh * (a22 - m)))


@nb.njit(cache=True)
def _lugre_linear(p, x, v, z, T, h, alpha, s2):
    """Exact solution over ``h`` of the LuGre plant with frozen bristle rate ``alpha``."""
    J = p[P_J]
    s0 = p[P_S0]
    s1 = p[P_S1]
    a11 = -(s1 + s2) / J
    a12 = -(s0 - s1 * alpha) / J
    a22 = -alpha
    den = s2 * alpha + s0
    det = den / J
    veq = T * alpha / den  # equilibrium: sigma0 z + sigma2 v = T, v = alpha z
    zeq = T / den
    d1 = v - veq
    d2 = z - zeq
    e11, e12, e21, e22 = _expm2(a11, a12, 1.0, a22, h)
    v1 = veq + e11 * d1 + e12 * d2
    z1 = zeq + e21 * d1 + e22 * d2
    r1 = (e11 - 1.0) * d1 + e12 * d2
    r2 = e21 * d1 + (e22 - 1.0) * d2
    # x(h) = x + veq h + [A^-1 (E - I) d]_v, A^-1 = [[a22, -a12], [-1, a11]] / det
    x1 = x + veq * h + (a22 * r1 - a12 * r2) / det
    return x1, v1, z1


@nb.njit(cache=True)
def _mean_abs(v0, v1):
    """Mean of ``|v|`` along a straight line from ``v0`` to ``v1``."""
    if v0 * v1 >= 0.0:
        return 0.5 * (abs(v0) + abs(v1))
    return 0.5 * (v0 * v0 + v1 * v1) / (abs(v0) + abs(v1))


@nb.njit(cache=True)
def _lugre_try(p, x, v, z, T, h, scale):
    """Coupled exponential solve over ``h`` (predictor-corrector on alpha)."""
    s0 = p[P_S0]
    vdir = v if v != 0.0 else T
    vbar = abs(v)
    x1, v1, z1 = x, v, z
    for _ in range(2):
        fc, fs, vs, s2 = direction_params(p, vdir, scale)
        g = stribeck_g(vbar, fc, fs, vs)
        alpha = s0 * vbar / g
        x1, v1, z1 = _lugre_linear(p, x, v, z, T, h, alpha, s2)
        vbar = _mean_abs(v, v1)
        vdir = v + v1
    return x1, v1, z1


MAX_HALVINGS = 10
# Relative excess over |z| <= Fs/sigma0 treated as accuracy-level (with Fs = Fc the steady
# state lies on the bound itself); the excess is clipped, a larger one refines the step.
Z_TOL = 1e-6


@nb.njit(cache=True)
def _lugre_sub(p, st, T, h, scale):
    """One sub-step of the exact LuGre integrator, refined where alpha changes too fast.

    The exact solution never leaves ``|z| <= Fs/sigma0`` (Canudas de Wit et al.
    1995). Where the frozen-alpha solve would (beyond a relative ``Z_TOL``), the step
    is halved, up to ``MAX_HALVINGS`` times; if that is not enough, ``z`` comes from
    the z-equation integrated over the distance travelled, and ``st[3]`` counts those
    sub-steps.
    """
    zmax = max(p[P_FS_P], p[P_FS_N]) * scale / p[P_S0]
    x, v, z = st[0], st[1], st[2]
    left = h
    hs = h
    hmin = h / (1 << MAX_HALVINGS)
    while left > 0.0:
        if hs > left:
            hs = left
        x1, v1, z1 = _lugre_try(p, x, v, z, T, hs, scale)
        if abs(z1) > zmax * (1.0 + Z_TOL):
            if hs > hmin * 1.5:
                hs *= 0.5
                continue
            # In distance s = int |v| dt the z-equation is dz/ds = sgn(v) - sigma0 z / g:
            # for one direction and g held, z relaxes exponentially over the distance
            # travelled, a convex combination that stays inside the bound.
            fc, fs, vs, s2 = direction_params(p, x1 - x, scale)
            g = stribeck_g(_mean_abs(v, v1), fc, fs, vs)
            zss = g / p[P_S0] if x1 >= x else -g / p[P_S0]
            z1 = zss + (z - zss) * math.exp(-p[P_S0] * abs(x1 - x) / g)
            st[3] += 1.0
        if abs(z1) > zmax:  # within Z_TOL: clip
            z1 = zmax if z1 > 0.0 else -zmax
        x, v, z = x1, v1, z1
        left -= hs
    st[0], st[1], st[2] = x, v, z


@nb.njit(cache=True)
def _lugre_euler(p, st, T, h, scale):
    """Naive forward Euler on the LuGre plant (diverges at 1 kHz on fcls2001)."""
    x, v, z = st[0], st[1], st[2]
    fc, fs, vs, s2 = direction_params(p, v, scale)
    g = stribeck_g(abs(v), fc, fs, vs)
    zdot = v - p[P_S0] * abs(v) * z / g
    F = p[P_S0] * z + p[P_S1] * zdot + s2 * v
    st[0] = x + h * v
    st[1] = v + h * (T - F) / p[P_J]
    st[2] = z + h * zdot


@nb.njit(cache=True)
def _slide(x, v, T, s, level, s2, J, t):
    """Sliding in direction ``s`` for time ``t``: ``J dv/dt = T - s level - s2 v``.

    Returns ``(x, v, t_used)``: stops early (``v = 0``) at a zero crossing.
    """
    f = (T - s * level) / J
    c = s2 / J
    if c > 0.0:
        vinf = f / c
        e = math.exp(-c * t)
        v1 = vinf + (v - vinf) * e
        if s * v1 < 0.0:
            # v(t0) = 0: exp(-c t0) = vinf / (vinf - v)
            t0 = -math.log(vinf / (vinf - v)) / c
            e0 = vinf / (vinf - v)
            return x + vinf * t0 + (v - vinf) * (1.0 - e0) / c, 0.0, t0
        return x + vinf * t + (v - vinf) * (1.0 - e) / c, v1, t
    v1 = v + f * t
    if s * v1 < 0.0:
        t0 = -v / f
        return x + v * t0 + 0.5 * f * t0 * t0, 0.0, t0
    return x + v * t + 0.5 * f * t * t, v1, t


@nb.njit(cache=True)
def _static_sub(p, st, T, h, scale, model):
    """One sub-step of a static friction model with stiction."""
    x, v = st[0], st[1]
    J = p[P_J]
    left = h
    for _ in range(4):
        if left <= 0.0:
            break
        if v == 0.0:
            s = 1.0 if T >= 0.0 else -1.0
            fc, fs, vs, s2 = direction_params(p, s, scale)
            if abs(T) <= breakaway_level(model, fc, fs):
                break  # stuck: the friction balances the applied torque
        else:
            s = 1.0 if v > 0.0 else -1.0
        fc, fs, vs, s2 = direction_params(p, s, scale)
        if model == MODEL_COULOMB:
            s2 = 0.0
        level = sliding_level(model, abs(v), fc, fs, vs)
        x1, v1, used = _slide(x, v, T, s, level, s2, J, left)
        # corrector: the level at the mean speed of the sub-step
        level = sliding_level(model, _mean_abs(v, v1), fc, fs, vs)
        x1, v1, used = _slide(x, v, T, s, level, s2, J, left)
        x, v = x1, v1
        left -= used
    st[0], st[1] = x, v


@nb.njit(cache=True)
def friction_now(p, st, T, scale):
    """Friction torque at the current state, N m (``T``: applied torque, for stiction)."""
    model = int(p[P_MODEL])
    v = st[1]
    fc, fs, vs, s2 = direction_params(p, v if v != 0.0 else T, scale)
    if model == MODEL_LUGRE:
        g = stribeck_g(abs(v), fc, fs, vs)
        zdot = v - p[P_S0] * abs(v) * st[2] / g
        return p[P_S0] * st[2] + p[P_S1] * zdot + s2 * v
    if v == 0.0:
        lim = breakaway_level(model, fc, fs)
        return min(max(T, -lim), lim)
    if model == MODEL_COULOMB:
        s2 = 0.0
    level = sliding_level(model, abs(v), fc, fs, vs)
    return (level if v > 0.0 else -level) + s2 * v


# Smallest |det A| of a Rosenbrock step, relative to the size of its terms.
DET_MIN = 1e-8


@nb.njit(cache=True)
def _lugre_rosenbrock(p, x, v, z, T, h, scale):
    """One exponential Rosenbrock-Euler step of the LuGre plant over ``h`` (``v != 0``).

    The right-hand side ``f(v, z)`` is replaced by its linearisation at the start,
    ``f(y0) + A (y - y0)`` with the full Jacobian ``A`` (``alpha``'s dependence on ``v``
    included), and that affine system is solved exactly (2x2 matrix exponential): second
    order, and exact for the bristle at its fixed point while the stick accelerates in
    steady sliding (``alpha' z = 1`` there), where a frozen ``alpha`` lags. Returns
    ``(x1, v1, z1, ok)``; ``ok`` is False where ``A`` is (nearly) singular
    (``DET_MIN``).
    """
    J = p[P_J]
    s0 = p[P_S0]
    s1 = p[P_S1]
    fc, fs, vs, s2 = direction_params(p, v, scale)
    av = abs(v)
    r = av / vs
    e = math.exp(-r * r)
    g = fc + (fs - fc) * e
    alpha = s0 * av / g
    dg = -2.0 * (fs - fc) * e * r / vs  # d g / d|v|
    dalpha = s0 * (g - av * dg) / (g * g)  # d alpha / d|v|
    if v < 0.0:
        dalpha = -dalpha
    fz = v - alpha * z
    fv = (T - s2 * v - s0 * z - s1 * fz) / J
    a21 = 1.0 - dalpha * z
    a22 = -alpha
    a11 = -(s2 + s1 * a21) / J
    a12 = -(s0 + s1 * a22) / J
    det = a11 * a22 - a12 * a21
    # a21 = 1 - alpha' z cancels at the bristle's fixed point (alpha' z = 1 with g flat):
    # det is then known only to the rounding of its terms before that cancellation, and
    # with sigma2 = 0 it vanishes (a singular A): refused, the frozen sub-steps take over
    if not abs(det) > DET_MIN * (abs(a11 * a22) + abs(a12) * (1.0 + abs(dalpha * z))):
        return x, v, z, False
    # d = y0 - y_eq = A^-1 f0, A^-1 = [[a22, -a12], [-a21, a11]] / det
    d1 = (a22 * fv - a12 * fz) / det
    d2 = (-a21 * fv + a11 * fz) / det
    e11, e12, e21, e22 = _expm2(a11, a12, a21, a22, h)
    v1 = v - d1 + e11 * d1 + e12 * d2
    z1 = z - d2 + e21 * d1 + e22 * d2
    r1 = (e11 - 1.0) * d1 + e12 * d2
    r2 = e21 * d1 + (e22 - 1.0) * d2
    # x(h) = x + v_eq h + [A^-1 (E - I) d]_v
    x1 = x + (v - d1) * h + (a22 * r1 - a12 * r2) / det
    return x1, v1, z1, True


@nb.njit(cache=True)
def _lugre_sample(p, st, T, t, dt, scale, tol, load_fn, lp, km, u):
    """Try the whole sample ``dt`` as one step; return 0 if accepted, else sub-steps.

    The step is :func:`_lugre_rosenbrock`, its local error estimated by step doubling:
    the sample in one step (``y_1``) and in two halves (``y_2``, the load torque taken
    again at mid-sample), their difference as a torque relative to ``Fs``,

        E = max(J |v_2 - v_1| / dt, sigma0 |z_2 - z_1|) / Fs

    (a velocity error ``dv`` over a sample is the torque ``J dv / dt``, a bristle error
    ``dz`` the torque ``sigma0 dz``). For a second-order step ``E`` is three times
    ``y_2``'s error, for a first-order one (a load held over the step) once. ``y_2`` is
    accepted (``st`` set, return 0) when ``E <= tol``, ``v`` keeps one sign, nonzero, at
    the four points, and ``|z|`` stays within the bound (``Z_TOL``). Otherwise ``st`` is
    untouched and ``plant.substeps`` (the frozen-``alpha`` sub-steps) are returned.
    """
    nsub = int(p[P_NSUB])
    fsmax = max(p[P_FS_P], p[P_FS_N]) * scale
    x, v, z = st[0], st[1], st[2]
    if not (fsmax > 0.0 and v != 0.0):
        return nsub
    xc, vc, zc, ok = _lugre_rosenbrock(p, x, v, z, T, dt, scale)
    if not (ok and v * vc > 0.0):
        return nsub
    h = 0.5 * dt
    xm, vm, zm, ok = _lugre_rosenbrock(p, x, v, z, T, h, scale)
    if not (ok and v * vm > 0.0):
        return nsub
    tm = km * u - load_fn(lp, t + h, xm, vm)
    x1, v1, z1, ok = _lugre_rosenbrock(p, xm, vm, zm, tm, h, scale)
    if not (ok and v * v1 > 0.0):
        return nsub
    zmax = fsmax / p[P_S0]
    if abs(z1) > zmax * (1.0 + Z_TOL) or abs(zm) > zmax * (1.0 + Z_TOL):
        return nsub
    err = max(p[P_J] * abs(v1 - vc) / dt, p[P_S0] * abs(z1 - zc)) / fsmax
    if not err <= tol:  # (a NaN estimate refines too)
        return nsub
    if abs(z1) > zmax:  # within Z_TOL: clip, as in :func:`_lugre_sub`
        z1 = zmax if z1 > 0.0 else -zmax
    st[0], st[1], st[2] = x1, v1, z1
    return 0


@nb.njit(cache=True)
def plant_step(p, st, u, t, dt, scale, load_fn, lp):
    """Advance the state ``st = [x, v, z, projections]`` over ``dt`` with ``u`` (V) held.

    The exact LuGre integrator with ``plant.substep_tol > 0`` first tries the whole
    sample as one sub-step (:func:`_lugre_sample`, its error estimate against the
    tolerance), else takes the sub-steps that estimate asks for (at most
    ``plant.substeps``); with ``substep_tol = 0``, and for every other model and
    integrator, ``plant.substeps`` equal sub-steps.
    """
    nsub = int(p[P_NSUB])
    model = int(p[P_MODEL])
    euler = int(p[P_INTEG]) == INTEG_EULER
    km = p[P_KM]
    tol = p[P_TOL]
    if model == MODEL_LUGRE and not euler and tol > 0.0:
        T = km * u - load_fn(lp, t, st[0], st[1])
        nsub = _lugre_sample(p, st, T, t, dt, scale, tol, load_fn, lp, km, u)
        if nsub == 0:
            return
    h = dt / nsub
    for j in range(nsub):
        T = km * u - load_fn(lp, t + j * h, st[0], st[1])
        if model == MODEL_LUGRE:
            if euler:
                _lugre_euler(p, st, T, h, scale)
            else:
                _lugre_sub(p, st, T, h, scale)
        else:
            _static_sub(p, st, T, h, scale, model)


OPEN_LOOP_SIG = types.void(types.float64[:], types.float64[:], types.float64, LOAD_FT,
                           types.float64[:], types.float64[:], types.float64[:, :])


@nb.njit(OPEN_LOOP_SIG, cache=True, nogil=True)  # nogil: identify simulates slips on threads
def open_loop(p, u, dt, load_fn, lp, st, out):
    """Drive the plant open loop with ``u[k]`` (V) held per sample.

    ``out[k] = [x, v, z]`` at each sample instant; ``st = [x, v, z, projections]``
    is the initial state, left at the final state. No friction drift (the scale is 1).
    """
    for k in range(u.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = st[0], st[1], st[2]
        plant_step(p, st, u[k], k * dt, dt, 1.0, load_fn, lp)


# builtin_load compiled a second time, as a C callback: a kernel called from Python with a
# jitted function as its argument has numba look up that function's compiled address on
# every call (about 60 us, as long as simulating a short slip); a cfunc's address is fixed
# (about 25 us). identify's step 3 makes some 10^5 such calls.
BUILTIN_LOAD_C = nb.cfunc(LOAD_SIG, cache=True)(builtin_load.py_func)


def open_loop_builtin(p, u, dt, lp, st, out):
    """:func:`open_loop` with the built-in load (:func:`builtin_load`, parameters ``lp``),
    for the many short simulations called from Python."""
    open_loop(p, u, dt, BUILTIN_LOAD_C, lp, st, out)
