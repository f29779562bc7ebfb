"""Compiled small-matrix kernels for the 1 kHz loop (numba, `cache=True`, no fastmath).

At 3x7 and 7x7 a numpy call costs about a microsecond of dispatch whatever it computes,
and one tick of the task-space algebra is some sixty of them. These functions do the
same algebra in explicit loops, compiled once (the machine code is cached on disk beside
this module, so later processes load it instead of compiling) and called once per stage:

- `task_terms`: everything `ArmModel.update` derives from Pinocchio's outputs (the
  equations are in app.model's docstring);
- `dob_momentum`, `dob_step`: the momentum form and the filter update of app.control.observer;
- `regulation_torque`, `reaching_torque`, `reaching_task_torque`: the laws of
  app.control.laws (eq. 12-13; eq. 21-25 as printed and in task form);
- `point_wrench_torque`: -J_p^T F of one wrench (app.model.ArmModel.external_torque);
- `actuator_torque`: the plant's torque limit and viscous friction (app.plant.Plant.step);
- `max_abs`: the runtime's finiteness and joint-speed checks (app.runtime.sim);
- `tick_outputs`: the per-tick copies into the runtime's TickOutput, the friction's and the
  external torque's task images, and the speed check.

The arithmetic is IEEE double without reassociation (no fastmath), so results are the
same run to run; the explicit loops are not bit-identical to numpy's matrix products
(summation order differs), so where a kernel replaced a numpy product it calls np.dot
(the same BLAS call) to keep the trajectories as they were (scripts/traj_hash.py).
All output arrays are preallocated by the caller and written in place.
The first call in a process without a cache compiles (about 3-4 s for all of them on a
2-core machine); with the on-disk cache a process loads them in about 0.1 s.
"""

from __future__ import annotations

import numpy as np
from numba import njit  # pyright: ignore[reportUnknownVariableType]

NV = 7


@njit(cache=True)
def _matmul(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out = A B, each entry summed over k in ascending order (A, B may be transposed views)."""
    for i in range(A.shape[0]):
        for j in range(B.shape[1]):
            s = 0.0
            for k in range(A.shape[1]):
                s += A[i, k] * B[k, j]
            out[i, j] = s


# TaskTerms (app.model) keeps all its arrays in one float64 buffer, so that `task_terms`
# takes them as one argument instead of seventeen (a compiled call costs about 50 ns per
# array argument): each array's name and shape, in buffer order, then its offset
TERMS_SHAPES: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("q", (NV,)), ("v", (NV,)), ("M", (NV, NV)), ("Minv", (NV, NV)), ("C", (NV, NV)), ("g", (NV,)),
    ("x", (3,)), ("xd", (3,)), ("J", (3, NV)), ("Jdot", (3, NV)), ("Lambda", (3, 3)),
    ("Lambda_dot", (3, 3)), ("JMpinv", (NV, 3)), ("Gamma", (3, 3)), ("eta", (3,)), ("mu_full", (3,)),
    ("Y", (NV, 3)),  # M^-1 J^T, a work array of task_terms
)
TERMS_OFFSETS: dict[str, int] = {}
TERMS_SIZE = 0
for _name, _shape in TERMS_SHAPES:
    TERMS_OFFSETS[_name] = TERMS_SIZE
    TERMS_SIZE += int(np.prod(_shape))
_T_Q, _T_V, _T_M, _T_MINV = TERMS_OFFSETS["q"], TERMS_OFFSETS["v"], TERMS_OFFSETS["M"], TERMS_OFFSETS["Minv"]
_T_C, _T_G, _T_X, _T_XD = TERMS_OFFSETS["C"], TERMS_OFFSETS["g"], TERMS_OFFSETS["x"], TERMS_OFFSETS["xd"]
_T_J, _T_JDOT, _T_LAM = TERMS_OFFSETS["J"], TERMS_OFFSETS["Jdot"], TERMS_OFFSETS["Lambda"]
_T_LAMDOT, _T_JM, _T_GAMMA = TERMS_OFFSETS["Lambda_dot"], TERMS_OFFSETS["JMpinv"], TERMS_OFFSETS["Gamma"]
_T_ETA, _T_MU, _T_Y = TERMS_OFFSETS["eta"], TERMS_OFFSETS["mu_full"], TERMS_OFFSETS["Y"]


@njit(cache=True)
def task_terms(q_in: np.ndarray, v_in: np.ndarray, x_in: np.ndarray, J6: np.ndarray,
               M_up: np.ndarray, Minv_up: np.ndarray, g_in: np.ndarray, Jd6: np.ndarray,
               C_in: np.ndarray, rates: bool, gamma: bool, mu: bool, terms: np.ndarray) -> float:
    """The task-space terms from Pinocchio's raw outputs, into the TaskTerms buffer `terms`
    (layout TERMS_SHAPES).

    `M_up`, `Minv_up`: crba / computeMinverse results (upper triangle valid, mirrored here);
    `J6`, `Jd6`: 6x7 frame Jacobian and its time variation (rows 0-2 used); `Jd6` and
    `C_in` are read only when `rates`. Returns det(J M^-1 J^T); when it is not > 0 the
    outputs after Minv are not valid (the caller raises).
    """
    n = NV
    q = terms[_T_Q:_T_Q + n]
    v = terms[_T_V:_T_V + n]
    M = terms[_T_M:_T_M + n * n].reshape((n, n))
    Minv = terms[_T_MINV:_T_MINV + n * n].reshape((n, n))
    C = terms[_T_C:_T_C + n * n].reshape((n, n))
    g = terms[_T_G:_T_G + n]
    x = terms[_T_X:_T_X + 3]
    xd = terms[_T_XD:_T_XD + 3]
    J = terms[_T_J:_T_J + 3 * n].reshape((3, n))
    Jdot = terms[_T_JDOT:_T_JDOT + 3 * n].reshape((3, n))
    Lam = terms[_T_LAM:_T_LAM + 9].reshape((3, 3))
    Lambda_dot = terms[_T_LAMDOT:_T_LAMDOT + 9].reshape((3, 3))
    JM = terms[_T_JM:_T_JM + 3 * n].reshape((n, 3))
    Gamma = terms[_T_GAMMA:_T_GAMMA + 9].reshape((3, 3))
    eta = terms[_T_ETA:_T_ETA + 3]
    mu_full = terms[_T_MU:_T_MU + 3]
    Y = terms[_T_Y:_T_Y + 3 * n].reshape((n, 3))
    for i in range(n):
        q[i] = q_in[i]
        v[i] = v_in[i]
        g[i] = g_in[i]
        for j in range(i, n):
            M[i, j] = M_up[i, j]
            M[j, i] = M_up[i, j]
            Minv[i, j] = Minv_up[i, j]
            Minv[j, i] = Minv_up[i, j]
    for r in range(3):
        x[r] = x_in[r]
        s = 0.0
        for j in range(n):
            J[r, j] = J6[r, j]
            s += J6[r, j] * v_in[j]
        xd[r] = s
    _matmul(Minv, J.T, Y)  # Y = M^-1 J^T (7x3)
    # A = J Y (symmetric): its upper triangle, inverted by the adjugate
    a = 0.0
    b = 0.0
    c = 0.0
    e = 0.0
    f = 0.0
    ii = 0.0
    for k in range(n):
        a += J[0, k] * Y[k, 0]
        b += J[0, k] * Y[k, 1]
        c += J[0, k] * Y[k, 2]
        e += J[1, k] * Y[k, 1]
        f += J[1, k] * Y[k, 2]
        ii += J[2, k] * Y[k, 2]
    c00 = e * ii - f * f
    c01 = c * f - b * ii
    c02 = b * f - c * e
    det = a * c00 + b * c01 + c * c02
    if not det > 0.0:
        return det
    rd = 1.0 / det
    c11 = a * ii - c * c
    c12 = b * c - a * f
    c22 = a * e - b * b
    Lam[0, 0] = c00 * rd
    Lam[0, 1] = c01 * rd
    Lam[0, 2] = c02 * rd
    Lam[1, 0] = c01 * rd
    Lam[1, 1] = c11 * rd
    Lam[1, 2] = c12 * rd
    Lam[2, 0] = c02 * rd
    Lam[2, 1] = c12 * rd
    Lam[2, 2] = c22 * rd
    # J_M+ = Y Lambda (7x3), eta = J_M+^T g
    for i in range(n):
        for r in range(3):
            JM[i, r] = Y[i, 0] * Lam[0, r] + Y[i, 1] * Lam[1, r] + Y[i, 2] * Lam[2, r]
    for r in range(3):
        s = 0.0
        for k in range(n):
            s += JM[k, r] * g_in[k]
        eta[r] = s
    if not rates:
        return det
    for r in range(3):
        for j in range(n):
            Jdot[r, j] = Jd6[r, j]
    for i in range(n):
        for j in range(n):
            C[i, j] = C_in[i, j]
    Jdv = np.empty(3)
    for r in range(3):
        s = 0.0
        for k in range(n):
            s += Jdot[r, k] * v_in[k]
        Jdv[r] = s
    if mu:
        # mu_full = J_M+^T C v - Lambda J_dot v
        Cv = np.empty(n)
        for i in range(n):
            s = 0.0
            for k in range(n):
                s += C[i, k] * v_in[k]
            Cv[i] = s
        for r in range(3):
            s = 0.0
            for k in range(n):
                s += JM[k, r] * Cv[k]
            mu_full[r] = s - (Lam[r, 0] * Jdv[0] + Lam[r, 1] * Jdv[1] + Lam[r, 2] * Jdv[2])
    if gamma:
        # Gamma = J_M+^T (C - M J_M+ J_dot) J_M+, as eq. (7) prints it
        MJ = np.empty((n, 3))
        _matmul(M, JM, MJ)
        CJ = np.empty((n, 3))
        for i in range(n):
            for r in range(3):
                s = 0.0
                for k in range(n):
                    s += (C[i, k] - (MJ[i, 0] * Jdot[0, k] + MJ[i, 1] * Jdot[1, k]
                                     + MJ[i, 2] * Jdot[2, k])) * JM[k, r]
                CJ[i, r] = s
        _matmul(JM.T, CJ, Gamma)
    # A_dot = J_dot Y + Y^T J_dot^T - Y^T (C + C^T) Y;  Lambda_dot = Lambda (-A_dot) Lambda
    CY = np.empty((n, 3))
    for i in range(n):
        for r in range(3):
            s = 0.0
            for k in range(n):
                s += (C[i, k] + C[k, i]) * Y[k, r]
            CY[i, r] = s
    nA = np.empty((3, 3))
    for r in range(3):
        for c_ in range(3):
            w = 0.0
            jy = 0.0
            jyt = 0.0
            for k in range(n):
                w += Y[k, r] * CY[k, c_]
                jy += Jdot[r, k] * Y[k, c_]
                jyt += Jdot[c_, k] * Y[k, r]
            nA[r, c_] = w - (jy + jyt)
    LA = np.empty((3, 3))
    for r in range(3):
        for c_ in range(3):
            LA[r, c_] = Lam[r, 0] * nA[0, c_] + Lam[r, 1] * nA[1, c_] + Lam[r, 2] * nA[2, c_]
    for r in range(3):
        for c_ in range(3):
            Lambda_dot[r, c_] = LA[r, 0] * Lam[0, c_] + LA[r, 1] * Lam[1, c_] + LA[r, 2] * Lam[2, c_]
    return det


@njit(cache=True)
def dob_momentum(nonlinear: bool, full: bool, mass: np.ndarray, damping: np.ndarray, xd: np.ndarray,
                 Lam: np.ndarray, Lam_dot: np.ndarray, mu_full: np.ndarray, Gamma: np.ndarray,
                 p: np.ndarray, h: np.ndarray) -> None:
    """p and h of the momentum form: lumped p = M_s' x_dot, h = B_s' x_dot; nonlinear
    p = Lambda x_dot, h = mu - Lambda_dot x_dot (mu = mu_full, or Gamma x_dot if not `full`)."""
    for r in range(3):
        if nonlinear:
            p[r] = Lam[r, 0] * xd[0] + Lam[r, 1] * xd[1] + Lam[r, 2] * xd[2]
            m = mu_full[r] if full else Gamma[r, 0] * xd[0] + Gamma[r, 1] * xd[1] + Gamma[r, 2] * xd[2]
            h[r] = m - (Lam_dot[r, 0] * xd[0] + Lam_dot[r, 1] * xd[1] + Lam_dot[r, 2] * xd[2])
        else:
            p[r] = mass[r] * xd[r]
            h[r] = damping[r] * xd[r]


# The discrete Q-filter's matrices (app.control.observer.DiscreteQ) packed for `dob_step`:
# Ad (3x3, row-major), B1, B2, C (3 each)
FILTER_SIZE = 18


@njit(cache=True)
def dob_step(nonlinear: bool, full: bool, mass: np.ndarray, damping: np.ndarray, terms: np.ndarray,
             filt: np.ndarray, x: np.ndarray, f: np.ndarray, xn: np.ndarray, y: np.ndarray) -> None:
    """xn = Ad x + B1 (f - h)^T - B2 p^T with p, h the momentum form at the state in the
    TaskTerms buffer `terms`, and the filter's next output y = C xn (np.dot, the same BLAS
    call as numpy's). `filt` packs Ad, B1, B2, C (FILTER_SIZE)."""
    xd = terms[_T_XD:_T_XD + 3]
    Lam = terms[_T_LAM:_T_LAM + 9].reshape((3, 3))
    Lam_dot = terms[_T_LAMDOT:_T_LAMDOT + 9].reshape((3, 3))
    Gamma = terms[_T_GAMMA:_T_GAMMA + 9].reshape((3, 3))
    p = np.empty(3)
    h = np.empty(3)
    dob_momentum(nonlinear, full, mass, damping, xd, Lam, Lam_dot, terms[_T_MU:_T_MU + 3], Gamma, p, h)
    Ad = filt[0:9].reshape((3, 3))
    B1 = filt[9:12]
    B2 = filt[12:15]
    for i in range(3):
        for ax in range(3):
            s = Ad[i, 0] * x[0, ax] + Ad[i, 1] * x[1, ax] + Ad[i, 2] * x[2, ax]
            xn[i, ax] = s + B1[i] * (f[ax] - h[ax]) - B2[i] * p[ax]
    yy = np.dot(filt[15:18], xn)
    for ax in range(3):
        y[ax] = yy[ax]


@njit(cache=True)
def _task_plus_null(f: np.ndarray, tau0: np.ndarray, J: np.ndarray, JM: np.ndarray, tau: np.ndarray) -> None:
    """tau = J^T f + N^T tau0 = tau0 + J^T (f - J_M+^T tau0) (eq. 12-13), so J_M+^T tau = f."""
    n = tau.shape[0]
    w = np.empty(3)
    for r in range(3):
        s = 0.0
        for k in range(n):
            s += JM[k, r] * tau0[k]
        w[r] = f[r] - s
    for i in range(n):
        tau[i] = tau0[i] + (J[0, i] * w[0] + J[1, i] * w[1] + J[2, i] * w[2])


@njit(cache=True)
def _reach_progress(x: np.ndarray, target: np.ndarray, dx0: float) -> tuple[float, float, float, float]:
    """(dx = x - target, and phi = clip(pi (|dx0| - |dx|) / (2 |dx0|), 0, pi/2)) of eq. (23), (25)."""
    d0 = x[0] - target[0]
    d1 = x[1] - target[1]
    d2 = x[2] - target[2]
    r = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    return d0, d1, d2, min(max(np.pi * (dx0 - r) / (2.0 * dx0), 0.0), 0.5 * np.pi)


@njit(cache=True)
def regulation_torque(K: np.ndarray, B: np.ndarray, x_ref: np.ndarray, f_hat: np.ndarray,
                      null_damping: float, null_stiffness: float, q_home: np.ndarray,
                      terms: np.ndarray, tau: np.ndarray, f: np.ndarray) -> None:
    """f = K (x_ref - x) - B x_dot + f_hat; tau = J^T f + N^T tau0 with
    tau0 = g - D_n v + K_n (q_home - q), N^T tau0 = tau0 - J^T J_M+^T tau0 (eq. 12-13);
    the state (x, x_dot, g, v, q, J, J_M+) from the TaskTerms buffer `terms`."""
    n = NV
    x = terms[_T_X:_T_X + 3]
    xd = terms[_T_XD:_T_XD + 3]
    g = terms[_T_G:_T_G + n]
    v = terms[_T_V:_T_V + n]
    q = terms[_T_Q:_T_Q + n]
    J = terms[_T_J:_T_J + 3 * n].reshape((3, n))
    JM = terms[_T_JM:_T_JM + 3 * n].reshape((n, 3))
    for r in range(3):
        f[r] = K[r] * (x_ref[r] - x[r]) - B[r] * xd[r] + f_hat[r]
    tau0 = np.empty(n)
    for i in range(n):
        t0 = g[i] - null_damping * v[i]
        if null_stiffness != 0.0:
            t0 += null_stiffness * (q_home[i] - q[i])
        tau0[i] = t0
    _task_plus_null(f, tau0, J, JM, tau)


@njit(cache=True)
def point_wrench_torque(J6: np.ndarray, origin: np.ndarray, point: np.ndarray, force: np.ndarray,
                        out: np.ndarray) -> None:
    """out -= J_p^T F, J_p = J_v - [r]x J_w the Jacobian of `point` (world) on a frame at
    `origin` with the 6xN frame Jacobian J6 (linear rows 0-2, angular 3-5, world axes)."""
    r0 = point[0] - origin[0]
    r1 = point[1] - origin[1]
    r2 = point[2] - origin[2]
    for j in range(out.shape[0]):
        w0 = J6[3, j]
        w1 = J6[4, j]
        w2 = J6[5, j]
        # v_point = v_origin + w x r = J_v - r x J_w
        p0 = J6[0, j] - (r1 * w2 - r2 * w1)
        p1 = J6[1, j] - (r2 * w0 - r0 * w2)
        p2 = J6[2, j] - (r0 * w1 - r1 * w0)
        out[j] -= p0 * force[0] + p1 * force[1] + p2 * force[2]


@njit(cache=True)
def max_abs(a: np.ndarray) -> float:
    """max |a_i| of a 1-D array; NaN if any entry is NaN (inf if any is infinite)."""
    m = 0.0
    for i in range(a.shape[0]):
        x = abs(a[i])
        if x != x:
            return x
        if x > m:
            m = x
    return m


# The plant's per-step joint arrays (app.plant.Plant) and the runtime's TickOutput arrays
# (app.runtime.sim) live in one buffer each too, for `tick_outputs`
PLANT_SHAPES: tuple[tuple[str, int], ...] = (("q", NV), ("v", NV), ("tau_applied", NV), ("tau_fric", NV),
                                             ("viscous", NV), ("total", NV))
OUT_SHAPES: tuple[tuple[str, int], ...] = (
    ("q", NV), ("v", NV), ("tau", NV), ("x", 3), ("x_ref", 3), ("f_hat", 3), ("f_ext", 3), ("eta", 3),
    ("f_fric", 3),
)


def _offsets(shapes: tuple[tuple[str, int], ...]) -> tuple[dict[str, int], int]:
    out: dict[str, int] = {}
    n = 0
    for name, size in shapes:
        out[name] = n
        n += size
    return out, n


PLANT_OFFSETS, PLANT_SIZE = _offsets(PLANT_SHAPES)
OUT_OFFSETS, OUT_SIZE = _offsets(OUT_SHAPES)
_P_Q, _P_V, _P_TAU, _P_FRIC, _P_VISC, _P_TOTAL = (
    PLANT_OFFSETS[k] for k in ("q", "v", "tau_applied", "tau_fric", "viscous", "total"))
_O_Q, _O_V, _O_TAU, _O_X, _O_XREF, _O_FHAT, _O_FEXT, _O_ETA, _O_FFRIC = (
    OUT_OFFSETS[k] for k in ("q", "v", "tau", "x", "x_ref", "f_hat", "f_ext", "eta", "f_fric"))


@njit(cache=True)
def tick_outputs(terms: np.ndarray, x_ref: np.ndarray, f_hat: np.ndarray, plant: np.ndarray,
                 ext: bool, tau_ext: np.ndarray, out: np.ndarray) -> float:
    """The runtime's per-tick outputs into the TickOutput buffer `out` (layout OUT_SHAPES):
    x, eta (from the TaskTerms buffer `terms`), x_ref, f_hat, and q, v, tau (from the plant
    buffer, layout PLANT_SHAPES) copied; the friction's task image f_fric = -J_M+^T tau_fric;
    f_ext = J_M+^T tau_ext if `ext`, else 0. Returns max |v_i| (NaN if any v_i is NaN), as
    `max_abs(v)`. The two products are np.dot, the same BLAS call as numpy's `np.dot`
    (so the same bits as the numpy code this replaced)."""
    n = NV
    JM = terms[_T_JM:_T_JM + 3 * n].reshape((n, 3))
    fric = np.dot(plant[_P_FRIC:_P_FRIC + n], JM)
    for r in range(3):
        out[_O_X + r] = terms[_T_X + r]
        out[_O_XREF + r] = x_ref[r]
        out[_O_FHAT + r] = f_hat[r]
        out[_O_ETA + r] = terms[_T_ETA + r]
        out[_O_FFRIC + r] = -fric[r]
    if ext:
        fe = np.dot(JM.T, tau_ext)
        for r in range(3):
            out[_O_FEXT + r] = fe[r]
    else:
        for r in range(3):
            out[_O_FEXT + r] = 0.0
    for i in range(n):
        out[_O_Q + i] = plant[_P_Q + i]
        out[_O_V + i] = plant[_P_V + i]
        out[_O_TAU + i] = plant[_P_TAU + i]
    return max_abs(plant[_P_V:_P_V + n])


@njit(cache=True)
def actuator_torque(tau: np.ndarray, limit: float, viscous_coef: float, plant: np.ndarray) -> None:
    """tau_applied = tau clipped to +-limit (no clipping if limit <= 0; NaN passes through),
    viscous = -b v, total = tau_applied + viscous: the plant's per-step joint torque, in
    (and v from) the plant buffer (layout PLANT_SHAPES)."""
    v = plant[_P_V:_P_V + NV]
    tau_applied = plant[_P_TAU:_P_TAU + NV]
    viscous = plant[_P_VISC:_P_VISC + NV]
    total = plant[_P_TOTAL:_P_TOTAL + NV]
    for i in range(NV):
        x = tau[i]
        if limit > 0.0:
            if x > limit:
                x = limit
            elif x < -limit:
                x = -limit
        tau_applied[i] = x
        viscous[i] = -viscous_coef * v[i]
        total[i] = x + viscous[i]


@njit(cache=True)
def reaching_torque(C: np.ndarray, f_mus: np.ndarray, k: float, a: np.ndarray, y: np.ndarray,
                    target: np.ndarray, dx0: float, terms: np.ndarray, f_hat: np.ndarray,
                    y_new: np.ndarray, tau: np.ndarray, f: np.ndarray) -> float:
    """One step of the reaching law (eq. 21-25, app.control.laws): returns phi, writes the
    muscle-filter state y_new = a y + (1 - a) [K_V v + k F_mus J^T dx], the torque
    tau = J^T f_hat + N^T g - y_new, and f = J_M+^T tau; the state (x, v, g, J, J_M+) from
    the TaskTerms buffer `terms`."""
    n = NV
    x = terms[_T_X:_T_X + 3]
    v = terms[_T_V:_T_V + n]
    g = terms[_T_G:_T_G + n]
    J = terms[_T_J:_T_J + 3 * n].reshape((3, n))
    JM = terms[_T_JM:_T_JM + 3 * n].reshape((n, 3))
    d0, d1, d2, phi = _reach_progress(x, target, dx0)
    s = np.sin(phi)
    c = np.cos(phi)
    _task_plus_null(f_hat, g, J, JM, tau)  # J^T f_hat + N^T g
    for i in range(n):
        cmd = C[i] * s * v[i] + k * f_mus[i] * c * (J[0, i] * d0 + J[1, i] * d1 + J[2, i] * d2)
        y_new[i] = a[i] * y[i] + (1.0 - a[i]) * cmd
        tau[i] -= y_new[i]
    for rr in range(3):
        acc = 0.0
        for i in range(n):
            acc += JM[i, rr] * tau[i]
        f[rr] = acc
    return phi


@njit(cache=True)
def reaching_task_torque(w2: float, c: float, a: float, ya: np.ndarray, target: np.ndarray, dx0: float,
                         terms: np.ndarray, Mn: np.ndarray, hn: np.ndarray, f_hat: np.ndarray,
                         null_damping: float, ya_new: np.ndarray, tau: np.ndarray, f: np.ndarray) -> float:
    """One step of the task-space form of the reaching law (app.control.laws): returns phi,
    writes the filtered acceleration command ya_new = a ya + (1 - a) [c sin(phi) x_dot +
    w2 cos(phi) dx], the task force f = -Mn ya_new + hn + f_hat, and the torque
    tau = J^T f + N^T tau0 with tau0 = g - D_n v (so f = J_M+^T tau); the state (x, x_dot,
    g, v, J, J_M+) from the TaskTerms buffer `terms`."""
    n = NV
    x = terms[_T_X:_T_X + 3]
    xd = terms[_T_XD:_T_XD + 3]
    g = terms[_T_G:_T_G + n]
    v = terms[_T_V:_T_V + n]
    J = terms[_T_J:_T_J + 3 * n].reshape((3, n))
    JM = terms[_T_JM:_T_JM + 3 * n].reshape((n, 3))
    d0, d1, d2, phi = _reach_progress(x, target, dx0)
    s = c * np.sin(phi)
    k = w2 * np.cos(phi)
    ya_new[0] = a * ya[0] + (1.0 - a) * (s * xd[0] + k * d0)
    ya_new[1] = a * ya[1] + (1.0 - a) * (s * xd[1] + k * d1)
    ya_new[2] = a * ya[2] + (1.0 - a) * (s * xd[2] + k * d2)
    for rr in range(3):
        f[rr] = hn[rr] + f_hat[rr] - (Mn[rr, 0] * ya_new[0] + Mn[rr, 1] * ya_new[1] + Mn[rr, 2] * ya_new[2])
    tau0 = np.empty(n)
    for i in range(n):
        tau0[i] = g[i] - null_damping * v[i]
    _task_plus_null(f, tau0, J, JM, tau)
    return phi
