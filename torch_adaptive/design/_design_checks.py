r"""Design checks of the paper's design procedure (steps 1-4 after eq. (88)), as data.

Each check is a pure function of the example's parameters returning a dataclass or a pandas
DataFrame; :func:`run_design_checks` collects them and ``torch-adaptive check`` prints them.

* Step 1: the observer gains k make s^n + k_1 s^{n-1} + ... + k_n Hurwitz (:func:`observer_polynomial_check`).
* Step 2: inequality (76) has a solution P > 0 (:func:`riccati_lmi_check`); an observer gain for which it
  has one, if any exists (:func:`feasible_observer_gain`).
* Step 3: the networks (8) and their node counts r_i (:func:`network_table`).
* Step 4: the guideline inequalities sigma/gamma_i >= (5/2) r_i, pi_{j+1} < 2,
  sigma/gamma_H >= (1/2 + 2 u_m) r_H (spec R2, R27; :func:`guideline_table`).
* Numerics: the DSC filter time constants and the observer poles against the RK4 step
  (:func:`step_size_table`); the input that exact tracking of the reference needs against the
  actuator limits (:func:`reference_feasibility`).

Inequality (76), with A the observer matrix of (18) (first column -k, ones on the superdiagonal),
c := 3 (4/3 + u_m) = 4 + 3 u_m and gbar' the known bound on |g'|:

    A^T P + P A + c P P + (gbar'^2 / 4) I <= -Q,   P = P^T > 0.

It is a Riccati inequality with a *positive* quadratic term, i.e. the bounded-real lemma with
B B^T = c I and C^T C = Q + (gbar'^2/4) I: for Hurwitz A it has a solution P > 0 if and only if

    || C (sI - A)^{-1} B ||_inf = sqrt(c) sup_w sigma_max( (Q + gbar'^2/4 I)^{1/2} (jwI - A)^{-1} ) < 1

(strict form; the boundary case = 1 aside), equivalently iff the Hamiltonian matrix
H = [[A, c I], [-(Q + gbar'^2/4 I), -A^T]] has no eigenvalue on the imaginary axis. When it holds, the
stabilising solution of the Riccati *equation* A^T P + P A + c P P + Q + gbar'^2/4 I = 0, taken from
H's stable invariant subspace (ordered real Schur form, scipy), is such a P (it satisfies (76) with
equality, and P > 0 because A^T P + P A < 0 with A Hurwitz). No SDP solver is needed.

Because A^{-1} e_1 = e_2 for every gain vector (n >= 2), sup_w sigma_max((jwI - A)^{-1}) >= 1, so
(76) can only be solvable (for some Q > 0 and some observer gains) if gbar'^2 (4 + 3 u_m) < 4.

Turned around (:func:`feasible_observer_gain`): with Q = q I the norm is
sqrt(c (gbar'^2/4 + q)) ||(sI - A)^{-1}||_inf, so one gain minimises it for every q, and
q_max = (gbar'^2/4)(1/norm_{Q->0}^2 - 1). For n = 2 the bound 1 on ||(sI - A)^{-1}||_inf is the infimum
over all Hurwitz gains, approached only as the poles go to infinity (the (2, 1) entry -k_2/p(s) keeps its
DC gain 1, the other entries fall as 1/|p|); with the poles bounded by |p| <= rho the search finds the
Butterworth placement k = (sqrt(2) rho, rho^2). Example 1 (u_m = 10, gbar' = 0.3): the paper's
k = (30, 50) gives 1.02, infeasible; k = (42.43, 900) (|p| = 30) gives 0.8756, feasible for q < 0.00685;
the infimum is 0.8746 (q < 1/c - gbar'^2/4 = 0.00691). Example 2 (u_m = 20, gbar' = 0.4):
gbar'^2 (4 + 3 u_m) = 10.24 >= 4, infeasible for every gain.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field

import numpy as np

from ._parameters import Parameters, spec_index

RK4_REAL_AXIS_LIMIT = 2.785293563405282  # RK4 stable on z = lambda dt real iff -2.785 < z <= 0


# ----------------------------------------------------------------------------------- step 1
def observer_matrix(observer_gain) -> np.ndarray:
    """A of the error dynamics (18): A[:, 0] = -k, A[i, i+1] = 1, (n, n)."""
    k = np.asarray(observer_gain, dtype=float).reshape(-1)
    n = k.size
    A = np.zeros((n, n))
    A[:, 0] = -k
    A[np.arange(n - 1), np.arange(1, n)] = 1.0
    return A


@dataclass(frozen=True)
class ObserverPolynomialCheck:
    """Design step 1: is s^n + k_1 s^{n-1} + ... + k_n Hurwitz?

    Attributes:
        gains: k_1..k_n. roots: the polynomial's roots (= eigenvalues of A).
        positive: every k_i > 0 (step 1 asks for a positive vector). hurwitz: every root has Re < 0.
    """

    gains: tuple[float, ...]
    roots: tuple[complex, ...]
    positive: bool
    hurwitz: bool

    @property
    def passed(self) -> bool:
        return self.positive and self.hurwitz


def observer_polynomial_check(observer_gain) -> ObserverPolynomialCheck:
    """Design step 1 / eq. (16): roots of s^n + k_1 s^{n-1} + ... + k_n."""
    k = np.asarray(observer_gain, dtype=float).reshape(-1)
    roots = np.roots(np.concatenate([[1.0], k]))
    roots = roots[np.argsort(-roots.real)]
    return ObserverPolynomialCheck(tuple(float(v) for v in k), tuple(complex(r) for r in roots),
                                   bool(np.all(k > 0)), bool(np.all(roots.real < 0)))


# ----------------------------------------------------------------------------------- step 2
@dataclass
class RiccatiLMICheck:
    """Design step 2: feasibility of inequality (76) and the P found.

    Attributes:
        feasible: a P = P^T > 0 satisfying (76) exists for the given Q.
        hinf_norm: || (Q + gbar'^2/4 I)^{1/2} (sI - A)^{-1} sqrt(c) ||_inf (inf if A is not Hurwitz);
            feasible iff < 1.
        peak_frequency: the w where that norm is attained.
        hamiltonian_eigenvalues: eigenvalues of H (imaginary-axis ones mean infeasible).
        P: the stabilising Riccati solution (None if infeasible). P_eigenvalues: its eigenvalues.
        residual_max_eig: largest eigenvalue of A^T P + P A + c P P + gbar'^2/4 I + Q (<= 0 means (76) holds).
        hinf_norm_q0: the same norm for Q -> 0; feasible for *some* Q > 0 iff < 1.
        q_max: the largest q with Q = q I feasible (0 if none; by bisection on the norm).
        gain_free_bound: gbar' sqrt(c)/2, a lower bound of hinf_norm_q0 for every observer gain.
        quad_coeff: c = 3 (4/3 + u_m). g_bar: gbar'. u_m: max(|u_min|, |u_max|). q: the Q = q I used.
        method: how feasibility was decided (one sentence).
    """

    feasible: bool
    hinf_norm: float
    peak_frequency: float
    hamiltonian_eigenvalues: np.ndarray
    P: np.ndarray | None
    P_eigenvalues: np.ndarray | None
    residual_max_eig: float
    hinf_norm_q0: float
    q_max: float
    gain_free_bound: float
    quad_coeff: float
    g_bar: float
    u_m: float
    q: float
    method: str = field(default=(
        "bounded-real lemma: (76) <=> ||(Q + gbar'^2/4 I)^(1/2) (sI - A)^(-1) sqrt(c)||_inf < 1 "
        "(frequency sweep + local refinement), cross-checked by the Hamiltonian "
        "[[A, cI], [-(Q + gbar'^2/4 I), -A^T]] having no imaginary-axis eigenvalue; P is the stabilising "
        "Riccati solution from its stable invariant subspace (ordered Schur, scipy.linalg.schur)"))


def _hinf_norm(A: np.ndarray, c: float, Qeff: np.ndarray) -> tuple[float, float]:
    """sup_w sigma_max(Qeff^{1/2} (jwI - A)^{-1}) sqrt(c) and its argmax w (A Hurwitz)."""
    from scipy.linalg import sqrtm
    from scipy.optimize import minimize_scalar

    n = A.shape[0]
    C = np.real(sqrtm(Qeff))
    eye = np.eye(n)

    def gains(w: np.ndarray) -> np.ndarray:  # sqrt(c) sigma_max(C (jwI - A)^{-1}) for each w, batched
        resolvent = np.linalg.inv(1j * w[:, None, None] * eye - A)
        return math.sqrt(c) * np.linalg.svd(C @ resolvent, compute_uv=False)[:, 0]

    def gain(w: float) -> float:
        return float(gains(np.array([w]))[0])

    scale = max(1.0, float(np.max(np.abs(np.linalg.eigvals(A)))))
    grid = np.concatenate([[0.0], np.logspace(-4, 3, 1400) * scale])
    values = gains(grid)
    i = int(np.argmax(values))
    best_w, best = float(grid[i]), float(values[i])
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    if hi > lo:
        res = minimize_scalar(lambda w: -gain(w), bounds=(lo, hi), method="bounded",
                              options={"xatol": 1e-10 * scale})
        if -res.fun > best:
            best_w, best = float(res.x), float(-res.fun)
    if best_w < 1e-6 * scale:  # the peak is the static gain
        best_w, best = 0.0, max(best, gain(0.0))
    return best, best_w


def _stabilizing_riccati(A: np.ndarray, c: float, Qeff: np.ndarray) -> np.ndarray | None:
    """P with A^T P + P A + c P P + Qeff = 0 and A + c P Hurwitz, from H's stable subspace."""
    from scipy.linalg import schur

    n = A.shape[0]
    H = np.block([[A, c * np.eye(n)], [-Qeff, -A.T]])
    T, Z, sdim = schur(H, output="real", sort="lhp")
    if sdim != n:
        return None
    U1, U2 = Z[:n, :n], Z[n:, :n]
    if np.linalg.cond(U1) > 1e12:
        return None
    P = U2 @ np.linalg.inv(U1)
    return 0.5 * (P + P.T)


def riccati_lmi_check(observer_gain, u_m: float, g_bar: float, q: float = 1.0) -> RiccatiLMICheck:
    r"""Design step 2: does A^T P + P A + 3(4/3 + u_m) P P + (gbar'^2/4) I <= -Q, eq. (76), have P > 0?

    Method (module docstring): the bounded-real lemma; the H-infinity norm by a frequency sweep,
    cross-checked by the imaginary-axis eigenvalues of the Hamiltonian; P from the ordered Schur form.

    Args:
        observer_gain: k_1..k_n (A as in (18)).
        u_m: the saturation bound of the analysis, max(|u_min|, |u_max|) (R2).
        g_bar: gbar', the known bound on |g'| (Assumption 2).
        q: Q = q I (step 2: "select a positive symmetric Q").

    Returns:
        A :class:`RiccatiLMICheck`.
    """
    if not q > 0:
        raise ValueError(f"Q: expected q > 0 for Q = q I, got {q!r}")
    A = observer_matrix(observer_gain)
    n = A.shape[0]
    c = 3.0 * (4.0 / 3.0 + u_m)  # 4 + 3 u_m
    base = (g_bar**2 / 4.0) * np.eye(n)
    Qeff = base + q * np.eye(n)
    H = np.block([[A, c * np.eye(n)], [-Qeff, -A.T]])
    h_eigs = np.linalg.eigvals(H)
    gain_free = g_bar * math.sqrt(c) / 2.0
    hurwitz = bool(np.all(np.linalg.eigvals(A).real < 0))
    if not hurwitz:
        return RiccatiLMICheck(False, math.inf, math.nan, h_eigs, None, None, math.nan, math.inf, 0.0,
                               gain_free, c, g_bar, u_m, q)
    norm, w_peak = _hinf_norm(A, c, Qeff)
    norm_q0, _ = _hinf_norm(A, c, base + 1e-12 * np.eye(n))
    scale = max(1.0, float(np.max(np.abs(h_eigs))))
    imaginary = bool(np.any(np.abs(h_eigs.real) < 1e-9 * scale))
    feasible = norm < 1.0 and not imaginary
    P = P_eigs = None
    residual = math.nan
    if feasible:
        P = _stabilizing_riccati(A, c, Qeff)
        if P is None:
            feasible = False
        else:
            P_eigs = np.linalg.eigvalsh(P)
            R = A.T @ P + P @ A + c * P @ P + base + q * np.eye(n)
            residual = float(np.max(np.linalg.eigvalsh(0.5 * (R + R.T))))
            feasible = bool(P_eigs.min() > 0)
    q_max = 0.0
    if norm_q0 < 1.0:  # the norm grows with q: bisect for norm(q) = 1
        lo, hi = 0.0, max(q, 1.0)
        while _hinf_norm(A, c, base + hi * np.eye(n))[0] < 1.0 and hi < 1e12:
            lo, hi = hi, 2.0 * hi
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if _hinf_norm(A, c, base + mid * np.eye(n))[0] < 1.0 else (lo, mid)
            if hi - lo <= 1e-9 * max(hi, 1e-12):
                break
        q_max = lo
    return RiccatiLMICheck(feasible, norm, w_peak, h_eigs, P, P_eigs, residual, norm_q0, q_max, gain_free, c,
                           g_bar, u_m, q)


# ----------------------------------------------------------------------------------- step 2: a gain for (76)
def _polymul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise product of polynomials (highest power first): (m, p) x (m, q) -> (m, p + q - 1)."""
    out = np.zeros((a.shape[0], a.shape[1] + b.shape[1] - 1))
    for j in range(b.shape[1]):
        out[:, j:j + a.shape[1]] += a * b[:, j:j + 1]
    return out


def _gains_from_placement(x: np.ndarray, order: int) -> np.ndarray:
    r"""Observer gains k (m, n) of the pole placements x (m, n), a box parametrisation of every Hurwitz k.

    x = [log rho_1, u_1, log rho_2, u_2, ..., (log rho_0 if n is odd)]: each pair is a quadratic factor
    whose fastest pole has magnitude rho; u in (0, 1] is a complex pair rho (-u +- j sqrt(1 - u^2))
    (damping u), u in [1, 2) the real pair -rho, -rho (2 - u) (u = 1: the double pole -rho in both
    readings); the lone real pole of odd n is -rho_0. Every Hurwitz s^n + k_1 s^(n-1) + ... + k_n is
    a product of such factors.
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    poly = np.ones((x.shape[0], 1))
    for i in range(order // 2):
        rho, u = np.exp(x[:, 2 * i]), x[:, 2 * i + 1]
        r = 2.0 - u  # slow/fast ratio of a real pair
        a1 = np.where(u <= 1.0, 2.0 * u * rho, rho * (1.0 + r))
        a0 = np.where(u <= 1.0, rho**2, rho**2 * r)
        poly = _polymul(poly, np.stack([np.ones_like(rho), a1, a0], axis=1))
    if order % 2:
        poly = _polymul(poly, np.stack([np.ones(x.shape[0]), np.exp(x[:, -1])], axis=1))
    return poly[:, 1:]


def _resolvent_peak(gains: np.ndarray, w: np.ndarray) -> np.ndarray:
    """max over the grid w of sigma_max((jwI - A)^(-1)) for each row of gains (m, n) (A of (18)); (m,).

    n = 2 in closed form: (jwI - A)^(-1) = [[s, 1], [-k_2, s + k_1]] / p(s), p(s) = s^2 + k_1 s + k_2, so
    ||.||_F^2 = (2 w^2 + 1 + k_1^2 + k_2^2) / |p|^2, |det| = 1/|p| and
    sigma_max^2 = (||.||_F^2 + sqrt(||.||_F^4 - 4 |det|^2)) / 2. Other n: batched inverse and SVD.
    """
    gains = np.atleast_2d(np.asarray(gains, dtype=float))
    m, n = gains.shape
    if n == 1:
        return 1.0 / np.abs(1j * w[None, :] + gains[:, :1]).min(axis=1)
    if n == 2:
        k1, k2 = gains[:, :1], gains[:, 1:]
        p2 = (k2 - w**2) ** 2 + (k1 * w) ** 2  # |p(jw)|^2, (m, W)
        fro = (2.0 * w**2 + 1.0 + k1**2 + k2**2) / p2
        smax2 = 0.5 * (fro + np.sqrt(np.maximum(fro**2 - 4.0 / p2, 0.0)))
        return np.sqrt(smax2.max(axis=1))
    A = np.zeros((m, n, n))
    A[:, :, 0] = -gains
    A[:, np.arange(n - 1), np.arange(1, n)] = 1.0
    resolvent = np.linalg.inv(1j * w[None, :, None, None] * np.eye(n) - A[:, None])
    return np.linalg.svd(resolvent, compute_uv=False)[..., 0].max(axis=1)


@dataclass
class FeasibleGain:
    r"""Design step 2 turned around: an observer gain k for which inequality (76) holds, if one exists.

    With Q = q I the weight of (76)'s bounded-real form is a multiple of I, so its norm factors as
    sqrt(c (gbar'^2/4 + q)) ||(sI - A)^(-1)||_inf: the gain that minimises the norm as Q -> 0 maximises
    q_max too, and q_max = (gbar'^2/4)(1/hinf_norm_q0^2 - 1) (module docstring).

    Attributes:
        observer_gain: the best k found (rounded to 4 significant digits; every figure is for this k).
        poles: roots of s^n + k_1 s^(n-1) + ... + k_n.
        hinf_norm_q0: the bounded-real norm of (76) as Q -> 0 with that k (:func:`riccati_lmi_check`).
        feasible: hinf_norm_q0 < 1, i.e. (76) has a P > 0 for Q = q I with 0 < q < q_max.
        q_max: the largest such q (bisection of :func:`riccati_lmi_check`; 0 if not feasible).
        check: :func:`riccati_lmi_check` of k at ``check.q`` (q if given, else q_max/2 when feasible,
            else 1), with its P.
        max_pole: the bound |p| <= max_pole on the observer poles the search kept to.
        norm_lower_bound: gbar' sqrt(c)/2, below which no gain goes (n >= 2; 0 for n = 1). For n = 2 it
            is the infimum over all Hurwitz k, approached as the poles go to infinity with damping
            >= 1/sqrt(2) and never attained.
        q_sup: 1/c - gbar'^2/4 (n >= 2, 0 if negative): no gain gives q_max above it (n = 2: the supremum).
        necessary_lhs: gbar'^2 (4 + 3 u_m); (76) can hold for some gain only if < 4 (n >= 2).
        ruled_out: the necessary condition fails, so no observer gain satisfies (76).
        reason: why no gain was found ("" when feasible).
        order, u_m, g_bar, q: the arguments; quad_coeff: c = 4 + 3 u_m.
        evaluations: norm evaluations of the search.
        method: how the search ran (one sentence).
    """

    observer_gain: tuple[float, ...]
    poles: tuple[complex, ...]
    hinf_norm_q0: float
    feasible: bool
    q_max: float
    check: RiccatiLMICheck
    max_pole: float
    norm_lower_bound: float
    q_sup: float
    necessary_lhs: float
    ruled_out: bool
    reason: str
    order: int
    u_m: float
    g_bar: float
    q: float | None
    quad_coeff: float
    evaluations: int
    method: str = field(default=(
        "minimise sup_w sigma_max((jwI - A)^(-1)) over pole placements with |p| <= max_pole (box "
        "parametrisation of every Hurwitz polynomial: quadratic factors by fastest-pole magnitude and "
        "damping/ratio, a real pole for odd n): coarse grid, then Nelder-Mead from the three best points; "
        "the norm and q_max of the result from riccati_lmi_check"))

    @property
    def feasible_at_q(self) -> bool | None:
        """(76) holds with Q = q I for the given q (None when no q was given)."""
        return None if self.q is None else bool(self.check.feasible)

    def summary(self) -> str:
        """One sentence: the gain and its figures, or why there is none."""
        k = ", ".join(f"{v:.4g}" for v in self.observer_gain)
        tail = ""
        if self.order == 2 and not self.ruled_out:
            tail = (f"; no gain does better than gbar' sqrt(c)/2 = {self.norm_lower_bound:.4g} (q < "
                    f"{self.q_sup:.4g}), approached only as the observer poles go to infinity")
        if self.feasible:
            return (f"k = ({k}) (poles |p| <= {self.max_pole:.4g}): norm {self.hinf_norm_q0:.4g} < 1, (76) "
                    f"holds for Q = qI with q < {self.q_max:.4g}{tail}.")
        return f"no observer gain satisfies (76): {self.reason}."


def feasible_observer_gain(order: int, u_m: float, g_bar: float, *, q: float | None = None,
                           max_pole: float = 30.0, min_pole_ratio: float = 1e-3) -> FeasibleGain:
    r"""An observer gain k for which (76) holds: minimise its bounded-real norm as Q -> 0 over Hurwitz k.

    The norm of (76) with Q -> 0 is gbar' sqrt(c)/2 ||(sI - A)^(-1)||_inf (c = 4 + 3 u_m), so the search
    minimises the scale-free ||(sI - A)^(-1)||_inf over the pole placements of s^n + k_1 s^(n-1) + ... + k_n
    with every pole in min_pole_ratio max_pole <= |p| <= max_pole. It is bounded because for n = 2 the
    infimum (1, i.e. the norm gbar' sqrt(c)/2) is approached only as the poles go to infinity: the
    (2, 1) entry -k_2/p(s) keeps its DC gain 1 while the other entries fall as 1/|p|. For n >= 3 the
    search is local (grid + Nelder-Mead), so a gain it misses may exist.

    Args:
        order: n, the number of observer gains.
        u_m: the saturation bound of the analysis, max(|u_min|, |u_max|) (R2).
        g_bar: gbar', the known bound on |g'| (Assumption 2).
        q: also check Q = q I with the gain found (``check``, ``feasible_at_q``); None: check q_max/2.
        max_pole: bound on the observer poles' magnitude (default 30: about the paper's Example 1
            observer, fastest pole 28.2).
        min_pole_ratio: the slowest pole allowed, as a fraction of max_pole.

    Returns:
        A :class:`FeasibleGain`.
    """
    from scipy.optimize import minimize

    order = int(order)
    if order < 1:
        raise ValueError(f"order: expected n >= 1, got {order!r}")
    if not max_pole > 0:
        raise ValueError(f"max_pole: expected > 0, got {max_pole!r}")
    if q is not None and not q > 0:
        raise ValueError(f"Q: expected q > 0 for Q = q I, got {q!r}")
    if not 0 < min_pole_ratio < 1:
        raise ValueError(f"min_pole_ratio: expected 0 < ratio < 1, got {min_pole_ratio!r}")
    c = 3.0 * (4.0 / 3.0 + u_m)
    bound = g_bar * math.sqrt(c) / 2.0 if order >= 2 else 0.0
    necessary_lhs = g_bar**2 * c
    ruled_out = order >= 2 and not necessary_lhs < 4.0
    q_sup = max(1.0 / c - g_bar**2 / 4.0, 0.0) if order >= 2 else math.inf

    # the box: [log rho_i, u_i] per quadratic factor, [log rho_0] for odd n
    lo_rho, hi_rho = math.log(min_pole_ratio * max_pole), math.log(max_pole)
    bounds = []
    for _ in range(order // 2):
        bounds += [(lo_rho, hi_rho), (0.05, 1.95)]
    if order % 2:
        bounds.append((lo_rho, hi_rho))
    dim = len(bounds)
    # frequencies: 0 and two decades either side of the pole range, 40 (coarse) / 120 (fine) per decade
    w_lo, w_hi = math.log10(min_pole_ratio * max_pole) - 2.0, math.log10(max_pole) + 2.0
    w_coarse = np.concatenate([[0.0], np.logspace(w_lo, w_hi, int(40 * (w_hi - w_lo)))])
    w_fine = np.concatenate([[0.0], np.logspace(w_lo, w_hi, int(120 * (w_hi - w_lo)))])

    budget = 1000 if order <= 2 else 300
    per_dim = max(2, int(round(budget ** (1.0 / dim))))
    if per_dim**dim <= 4 * budget:
        axes = [np.linspace(a + 1e-9, b - 1e-9, per_dim) for a, b in bounds]
        grid = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    else:
        rng = np.random.default_rng(0)
        lows, highs = np.array(bounds).T
        grid = lows + (highs - lows) * rng.random((budget, dim))
    peaks = np.concatenate([_resolvent_peak(_gains_from_placement(chunk, order), w_coarse)
                            for chunk in np.array_split(grid, max(1, grid.shape[0] // 250))])
    evaluations = grid.shape[0]

    def objective(x: np.ndarray) -> float:
        return float(np.log(_resolvent_peak(_gains_from_placement(x[None], order), w_fine)[0]))

    best_x, best_f = grid[int(np.argmin(peaks))], math.inf
    for i in np.argsort(peaks)[:3]:
        res = minimize(objective, grid[i], method="Nelder-Mead", bounds=bounds,
                       options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 400 * dim})
        evaluations += int(res.nfev)
        if res.fun < best_f:
            best_x, best_f = res.x, float(res.fun)
    gains = _gains_from_placement(best_x[None], order)[0]
    gains = np.array([float(f"{v:.4g}") for v in gains])  # the printed k reproduces the printed figures

    base = riccati_lmi_check(gains, u_m, g_bar, 1.0 if q is None else q)
    feasible = bool(base.hinf_norm_q0 < 1.0)
    q_max = base.q_max if feasible else 0.0
    check = base
    if q is None and feasible and q_max > 0:
        check = riccati_lmi_check(gains, u_m, g_bar, 0.5 * q_max)
    reason = ""
    if ruled_out:
        reason = (f"gbar'^2 (4 + 3 u_m) = {g_bar:g}^2 x {c:g} = {necessary_lhs:.4g} >= 4, and since A^(-1) e_1 "
                  f"= e_2 for every k, ||(sI - A)^(-1)||_inf >= 1, so the norm is >= gbar' sqrt(c)/2 = "
                  f"{bound:.4g} >= 1 for every observer gain")
    elif not feasible:
        reason = (f"the best gain with observer poles |p| <= {max_pole:.4g}, k = ("
                  + ", ".join(f"{v:.4g}" for v in gains) + f"), has norm {base.hinf_norm_q0:.4g} >= 1"
                  + (f" (faster observers approach gbar' sqrt(c)/2 = {bound:.4g} < 1: raise max_pole)"
                     if order == 2 else " (a local search: another max_pole may find one)"))
    obs = observer_polynomial_check(gains)
    return FeasibleGain(tuple(float(v) for v in gains), obs.roots, float(base.hinf_norm_q0), feasible,
                        float(q_max), check, float(max_pole), float(bound), float(q_sup), float(necessary_lhs),
                        bool(ruled_out), reason, order, float(u_m), float(g_bar), q, float(c), evaluations)


# ----------------------------------------------------------------------------------- step 3
def network_nodes(order: int, nodes_per_dim: int, nodes_per_dim_S: int | None = None) -> dict[str, int]:
    """Node counts r of the networks of spec §2: W_s1 (q), W_i (q^max(i,2)), W_H (q^n), W_S (q_S^(n+2))."""
    q, qs = int(nodes_per_dim), int(nodes_per_dim if nodes_per_dim_S is None else nodes_per_dim_S)
    nodes = {"W_s1": q}
    for i in range(1, order + 1):
        nodes[f"W_{i}"] = q ** max(i, 2)
    nodes["W_H"] = q**order
    nodes["W_S"] = qs ** (order + 2)
    return nodes


def as_parameters(order: int, params) -> Parameters:
    """``params`` as validated :class:`~torch_adaptive.design._parameters.Parameters` of order n: a Parameters is
    returned as it is; a table of spec names (plant names included) is checked (``from_spec``)."""
    if isinstance(params, Parameters):
        return params
    index = spec_index(order)
    others = [name for name in params if name not in index]  # the plant's own names
    for name in others:
        close = difflib.get_close_matches(name, list(index), n=1, cutoff=0.8)
        if close:  # sigam: a typo of a spec name, not a plant's parameter
            raise ValueError(f"{name}: unknown parameter (did you mean {close[0]}?)")
    return Parameters.from_spec(params, order, others)


def _actuator_bound(p: Parameters) -> float:
    """u_m = max(|u_min|, |u_max|) (R2), over the plants."""
    return max(float(np.max(np.abs(np.asarray(p.actuator.u_min, dtype=float)))),
               float(np.max(np.abs(np.asarray(p.actuator.u_max, dtype=float)))))


def network_table(order: int, params):
    """Design step 3: the RBF networks (8), their inputs, node counts and the shared grid.

    Args:
        params: :class:`~torch_adaptive.design._parameters.Parameters` or a table of spec names.
    """
    import pandas as pd

    net = as_parameters(order, params).networks
    nodes = network_nodes(order, int(net.nodes), int(net.nodes_input))
    hats = ", ".join(f"Xhat_{j}" for j in range(2, order + 1))
    inputs = {"W_s1": "[y]", "W_H": f"[y, {hats}]", "W_S": f"[y, {hats}, Hhat, I]"}
    for i in range(1, order + 1):
        inputs[f"W_{i}"] = "[y, " + ", ".join(f"Xhat_{j}" for j in range(2, max(i, 2) + 1)) + "]"
    estimates = {"W_s1": "F_1(X_1)  (31)", "W_1": "Fbar_1 = (g'-1) X_2 + F_1  (11)", "W_H": "H  (11)",
                 "W_S": "the delay term (66)"}
    def per_axis(name: str) -> int:  # W_S has its own count per axis (nodes_S), the others nodes
        return int(net.nodes_input) if name == "W_S" else int(net.nodes)

    rows = []
    for name, r in nodes.items():
        rows.append({"network": name, "estimates": estimates.get(name, f"F_{name[2:]}  (11)"),
                     "input": inputs[name], "nodes r": r,
                     "grid": f"linspace({net.lo}, {net.hi}, {per_axis(name)})^d, width {net.width}"})
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------------- step 4
def guideline_table(order: int, params):
    """Design step 4 (after (88); spec R27): each guideline inequality with its two sides.

    Rows: sigma/gamma_i >= (5/2) r_i for i = 1..n; pi_{j+1} < 2 for j = 1..n-1;
    sigma/gamma_H >= (1/2 + 2 u_m) r_H with u_m = max(|u_min|, |u_max|) (R2).

    Returns:
        DataFrame with columns ``guideline``, ``lhs``, ``relation``, ``rhs``, ``passed``.
    """
    import pandas as pd

    p = as_parameters(order, params)
    nodes = network_nodes(order, int(p.networks.nodes))
    sigma = float(p.gains.leak)
    u_m = _actuator_bound(p)
    rows = []
    for i in range(1, order + 1):
        gamma = float(p.gains.adapt[i - 1])  # gamma_i
        lhs = sigma / gamma if gamma != 0 else math.inf
        rhs = 2.5 * nodes[f"W_{i}"]
        rows.append({"guideline": f"sigma/gamma_{i} >= (5/2) r_{i}", "lhs": lhs, "relation": ">=", "rhs": rhs,
                     "passed": lhs >= rhs, "detail": f"{sigma:g}/{gamma:g} vs 2.5*{nodes[f'W_{i}']}"})
    for j in range(1, order):
        pi = float(p.gains.filter_time[j - 1])  # pi_(j+1)
        rows.append({"guideline": f"pi_{j + 1} < 2", "lhs": pi, "relation": "<", "rhs": 2.0,
                     "passed": pi < 2.0, "detail": "DSC filter time constant (27)"})
    gamma_h = float(p.gains.adapt_input)  # gamma_H
    lhs = sigma / gamma_h if gamma_h != 0 else math.inf
    rhs = (0.5 + 2.0 * u_m) * nodes["W_H"]
    rows.append({"guideline": "sigma/gamma_H >= (1/2 + 2 u_m) r_H", "lhs": lhs, "relation": ">=", "rhs": rhs,
                 "passed": lhs >= rhs,
                 "detail": f"{sigma:g}/{gamma_h:g} vs (0.5 + 2*{u_m:g})*{nodes['W_H']}"})
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------------- numerics
def rk4_amplification(z: complex) -> complex:
    """R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24; classical RK4 and the 3/8 rule are stable iff |R| <= 1."""
    return 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24


def step_size_table(order: int, params, dt: float):
    """The RK4 step against the fast linear modes: DSC filters omegadot = -omega/pi and the observer poles.

    Rows: for each pi_i, dt/pi_i against the RK4 real-axis limit 2.785 and pi_i/dt (steps per time
    constant); for each observer pole p, dt |p| and |R(p dt)| (RK4 stable iff <= 1); tau/dt (the
    delay queue needs tau >= dt, the torchdiffeq path tau >= 2 dt, spec §7).
    """
    import pandas as pd

    record = as_parameters(order, params)
    rows = []
    for i in range(2, order + 1):
        pi = float(record.gains.filter_time[i - 2])  # pi_i
        ratio = dt / pi if pi > 0 else math.inf
        rows.append({"mode": f"DSC filter pi_{i} = {pi:g}", "quantity": "dt/pi", "value": ratio,
                     "limit": f"< {RK4_REAL_AXIS_LIMIT:.3f}", "passed": ratio < RK4_REAL_AXIS_LIMIT,
                     "note": f"{pi / dt:.1f} steps per time constant" if pi > 0 else "pi <= 0"})
    roots = observer_polynomial_check(list(record.observer.gains)).roots  # k_1..k_n (17)
    for p in roots:
        amp = abs(rk4_amplification(p * dt))
        label = f"{p.real:.4g}" if p.imag == 0 else f"{p.real:.4g}{p.imag:+.4g}j"
        rows.append({"mode": f"observer pole {label}", "quantity": "dt*|p|", "value": dt * abs(p),
                     "limit": "|R(p dt)| <= 1", "passed": amp <= 1.0,
                     "note": (f"|R(p dt)| = {amp:.4f}; 1/|p| = {1 / abs(p):.4g}" if abs(p) > 0
                              else "pole at 0")})
    tau = float(record.actuator.delay)
    rows.append({"mode": f"input delay tau = {tau:g}", "quantity": "tau/dt", "value": tau / dt,
                 "limit": ">= 2",
                 "passed": tau / dt >= 2 - 1e-9, "note": "delay queue: tau >= dt (fused), >= 2 dt "
                                                         "(torchdiffeq)"})
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------------- the reference
@dataclass
class ReferenceFeasibility:
    """The input that exact tracking of y_r needs, against the actuator range [u_min, u_max].

    Attributes:
        t: times of the check.
        u_received: the input the plant must receive at t, u(t - tau) (Example 1: the inverse of (89)).
        u_required: the actuator output that delivers it, u(t) = u_received(t + tau).
        u_min, u_max: actuator limits.
        max_abs_received, frac_outside_received: max |u_received| and the fraction of the grid with
            u_received outside [u_min, u_max] (the numbers of spec R19).
        max_abs_u, frac_outside: the same for u_required (the actuator's own time axis).
        summary: one line.
        x_required: the state path of exact tracking, (T, n).
    """

    t: np.ndarray
    u_received: np.ndarray
    u_required: np.ndarray
    u_min: float
    u_max: float
    max_abs_received: float
    frac_outside_received: float
    max_abs_u: float
    frac_outside: float
    summary: str
    x_required: np.ndarray | None = None


def exact_tracking_input_example1(t, params: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Plant inversion of Example 1 (89) along x_1 = y_r = cos t (spec R19).

    x_2 = (ydot_r + x_1/(1 + x_1^4) - d1_amp sin(t/3)) / g_1,
    u_d = (xdot_2 + x_2 exp(-x_1^2) + d2_amp cos(t/6)) (a_2 + tanh(1 + x_1)) / b_2,
    with xdot_2 from differentiating the closed form. u_d(t) = u(t - tau) is the input the plant
    must receive at t; the actuator must therefore output u(t) = u_d(t + tau).

    Args:
        t: times.
        params: the example's parameters (g1, b2, a2, d1_amp, d2_amp).

    Returns:
        (u_d(t), x_1(t), x_2(t)): the input the plant must receive at t and the state path.
    """
    s = np.asarray(t, dtype=float)
    g1, b2, a2 = float(params["g1"]), float(params["b2"]), float(params["a2"])
    d1, d2 = float(params["d1_amp"]), float(params["d2_amp"])
    c, sn = np.cos(s), np.sin(s)
    x1, x1_dot, x1_ddot = c, -sn, -c  # x_1 = y_r = cos t
    w = c / (1 + c**4)  # x_1/(1 + x_1^4)
    w_dot = -sn * (1 - 3 * c**4) / (1 + c**4) ** 2  # its time derivative along x_1 = cos t
    x2 = (x1_dot + w - d1 * np.sin(s / 3)) / g1  # (89), first row solved for x_2
    x2_dot = (x1_ddot + w_dot - d1 / 3 * np.cos(s / 3)) / g1
    u_d = (x2_dot + x2 * np.exp(-x1**2) + d2 * np.cos(s / 6)) * (a2 + np.tanh(1 + x1)) / b2  # (89), row 2
    return u_d, x1, x2


def reference_feasibility(example: str, params, t_end: float,
                          dt: float = 1e-3) -> ReferenceFeasibility | None:
    """Can the actuator produce the input exact tracking needs? (Example 1: R19; Example 2: steady states.)

    Example 1: the inverse of (89) along cos t on [0, t_end] (spec R19: max |u| = 16.1, |u| > 10
    during 32 % of the time, for the input the plant receives). Example 2: the steady-state inlet
    concentration C_Ai for y = y_r before and after the load step (spec §11.2: 9.57 and 6.50 mol/L,
    C_A1 = 2.651 and 2.151). Other examples: None.

    Args:
        params: :class:`~torch_adaptive.design._parameters.Parameters` or a table of spec names (plant names included).
    """
    from ._examples import get_example

    record = as_parameters(get_example(example).order, params)
    plant = record.plant.own  # the plant's own parameters, by name (g1, b2, ... or V1, F1, ...)
    u_min, u_max = float(record.actuator.u_min), float(record.actuator.u_max)
    if example == "example1":
        tau = float(record.actuator.delay)
        t = np.arange(0.0, t_end + 0.5 * dt, dt)
        received, x1, x2 = exact_tracking_input_example1(t, plant)
        required, _, _ = exact_tracking_input_example1(t + tau, plant)  # u(t) = u_d(t + tau)

        def stats(u):
            return float(np.max(np.abs(u))), float(np.mean((u > u_max) | (u < u_min)))

        (m_rec, f_rec), (m_req, f_req) = stats(received), stats(required)
        verdict = "exact tracking is impossible" if max(f_rec, f_req) > 0 else "inside the range"
        summary = (f"exact tracking of y_r = cos t needs max |u(t - tau)| = {m_rec:.1f}, outside "
                   f"[{u_min:g}, {u_max:g}] {100 * f_rec:.0f} % of [0, {t_end:g}] (actuator output u(t) = "
                   f"u_d(t + tau): max {m_req:.1f}, {100 * f_req:.0f} %): {verdict}")
        return ReferenceFeasibility(t, received, required, u_min, u_max, m_rec, f_rec, m_req, f_req, summary,
                                    np.stack([x1, x2], axis=1))
    if example == "example2":
        y = 1.15
        F1, F2, Fi = float(plant["F1"]), float(plant["F2"]), float(plant["Fi"])
        V1, V2 = float(plant["V1"]), float(plant["V2"])
        kr1, kr2 = float(plant["kr1"]), float(plant["kr2"])
        d2, d1 = float(plant["d2"]), float(plant["d1_step"])
        t_step = float(plant["t_step"])
        values = []
        for load in (0.0, d1):
            ca1 = (F2 / V2 * y + kr2 * y**2 - load / V2) / (F1 / V2)  # dC_A2/dt = 0, (100)
            cai = (F1 / V1 * ca1 + kr1 * ca1**2 - d2 / V1) / (Fi / V1)  # dC_A1/dt = 0, (100)
            values.append((ca1, cai))
        t = np.array([0.0, t_step])
        u = np.array([v[1] for v in values])
        frac = float(np.mean((u > u_max) | (u < u_min)))
        summary = (f"steady state at y = {y}: C_A1 = {values[0][0]:.3f}, C_Ai = {values[0][1]:.2f} (d_1 = "
                   "0); "
                   f"C_A1 = {values[1][0]:.3f}, C_Ai = {values[1][1]:.2f} (d_1 = {d1:g}, t >= {t_step:g}); "
                   + ("inside" if frac == 0 else "OUTSIDE") + f" [{u_min:g}, {u_max:g}]")
        m = float(np.max(np.abs(u)))
        return ReferenceFeasibility(t, u, u, u_min, u_max, m, frac, m, frac, summary,
                                    np.array([[y, v[0]] for v in values]))
    return None


# ----------------------------------------------------------------------------------- all of it
@dataclass
class DesignReport:
    """Every design check of one example and parameter set (see the module docstring)."""

    example: str
    params: dict
    dt: float
    observer: ObserverPolynomialCheck
    lmi: RiccatiLMICheck
    networks: object  # DataFrame
    guidelines: object  # DataFrame
    step_sizes: object  # DataFrame
    reference: ReferenceFeasibility | None
    feasible_gain: FeasibleGain | None = None  # a gain for which (76) holds, if any (:func:`feasible_observer_gain`)

    @property
    def passed(self) -> bool:
        """All of steps 1, 2 and 4 hold (the numerics and the reference are reported, not required)."""
        return bool(self.observer.passed and self.lmi.feasible and self.guidelines["passed"].all())


def control_coefficient_bound(example: str, params) -> float:
    """|g'| = |g_1 ... g_{n-1} sign(G_n)| of the nominal plant (Remark 1), the least admissible gbar'."""
    import torch

    from ._examples import get_example

    spec = get_example(example)
    plant_params = dict(params.plant.own) if isinstance(params, Parameters) else {
        k: params[k] for k in spec.plant_params}
    x0 = torch.zeros(1, spec.order, dtype=torch.float64)
    plant = spec.plant(1, x0, torch.float64, **plant_params)
    return float(plant.ctrl_coeffs().prod(dim=1).abs()[0])


def run_design_checks(example: str, params, *, dt: float | None = None, q: float = 1.0,
                      g_bar: float | None = None, t_end: float | None = None,
                      max_pole: float | None = None) -> DesignReport:
    """All design checks for ``example`` with resolved parameters ``params`` (spec names).

    Args:
        example: ``"example1"`` or ``"example2"`` (or a chain benchmark name).
        params: :class:`~torch_adaptive.design._parameters.Parameters` (e.g. those of
            :func:`torch_adaptive.design._examples.resolve_config`, used as they are), or a table of spec names,
            validated here.
        dt: the integration step (default: the example's).
        q: Q = q I in (76).
        g_bar: gbar' of (76) (default: |g'| of the nominal plant).
        t_end: horizon of the reference check (default: the example's).
        max_pole: the observer-pole bound of the search for a gain satisfying (76) (default: the
            fastest pole of the example's gains, so the gain found is no faster than theirs; 30 if
            they are not Hurwitz).
    """
    from ._examples import get_example

    spec = get_example(example)
    n = spec.order
    dt = spec.dt if dt is None else float(dt)
    t_end = spec.t_end if t_end is None else float(t_end)
    p = spec.parameters(params if isinstance(params, Parameters) else dict(params))  # validated once, here
    gains = [float(k) for k in p.observer.gains]  # k_1..k_n (17)
    u_m = _actuator_bound(p)
    g_bar = control_coefficient_bound(spec.name, p) if g_bar is None else float(g_bar)
    observer = observer_polynomial_check(gains)
    if max_pole is None:
        fastest = max(abs(r) for r in observer.roots)
        max_pole = fastest if observer.hurwitz and fastest > 0 else 30.0
    return DesignReport(
        example=spec.name, params=params, dt=dt,
        observer=observer,
        lmi=riccati_lmi_check(gains, u_m, g_bar, q),
        networks=network_table(n, p),
        guidelines=guideline_table(n, p),
        step_sizes=step_size_table(n, p, dt),
        reference=reference_feasibility(spec.name, p, t_end),
        feasible_gain=feasible_observer_gain(n, u_m, g_bar, max_pole=float(max_pole)),
    )
