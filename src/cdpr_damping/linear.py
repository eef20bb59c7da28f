"""Linear model about the equilibrium (paper eq. 22-25) and its zero-order-hold discretisation.

State ``x = [dx, dxdot]`` (deviation of the pose from x_e and its rate, SI), input ``u`` the
binary valve commands (one per thruster, 0 or 1), output ``y = dx``::

    M dxddot + D_x dxdot + K_x dx = W_ax u          (eq. 22, D_x = 0 unless cable damping is on)
    A = [[0, I], [-M^-1 K_x, -M^-1 D_x]],  B = [[0], [M^-1 W_ax]],  C = [I, 0],  D = 0  (eq. 24)
    x[k+1] = Ad x[k] + Bd u[k]                      (eq. 25, zero-order hold at Ts)

Names follow python-control: ``A, B, C, D, dt`` (``dt = 0`` continuous, ``dt > 0`` discrete).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import scipy.linalg

from .dynamics import mass_matrix
from .kinematics import W_ax
from .robot import Robot
from .statics import damping_matrix, stiffness_matrix

__all__ = ["LinearModel", "StateSpace", "c2d", "continuous_matrices", "linearize",
           "modal_analysis", "van_loan", "zoh_pair"]


@dataclass(frozen=True)
class StateSpace:
    """A state-space model ``(A, B, C, D)``, continuous (``dt = 0``) or discrete (``dt > 0``).

    ``xdot = A x + B u`` (continuous) or ``x[k+1] = A x[k] + B u[k]`` (discrete, period
    ``dt``), and ``y = C x + D u``; names as in python-control.

    Parameters
    ----------
    A : ndarray, shape (nx, nx)
        State matrix.
    B : ndarray, shape (nx, nu)
        Input matrix.
    C : ndarray, shape (ny, nx)
        Output matrix.
    D : ndarray, shape (ny, nu)
        Feedthrough matrix.
    dt : float
        0 for a continuous model, else the sampling period in s.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float = 0.0

    @property
    def nstates(self) -> int:
        """Number of states nx (2 n for a robot: ``[dx, dxdot]``)."""
        return self.A.shape[0]

    @property
    def ninputs(self) -> int:
        """Number of inputs nu (one valve command per thruster)."""
        return self.B.shape[1]

    @property
    def noutputs(self) -> int:
        """Number of outputs ny (the n pose deviations)."""
        return self.C.shape[0]

    def isctime(self) -> bool:
        """Whether the model is continuous-time.

        Returns
        -------
        bool
            ``True`` when ``dt == 0``.
        """
        return self.dt == 0.0

    def to_control(self):
        """This model as a python-control ``StateSpace`` (needs the ``control`` extra).

        Returns
        -------
        control.StateSpace
            The same matrices and ``dt``.

        Raises
        ------
        ImportError
            When python-control is not installed (the message says how to install it).
        """
        try:
            import control
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("exporting to python-control needs it installed: "
                              "pip install \"cdpr-damping[control]\"  (or pip install control)"
                              ) from exc
        return control.StateSpace(self.A, self.B, self.C, self.D, self.dt)


def c2d(sys: StateSpace, Ts: float, method: str = "zoh") -> StateSpace:
    """Discretise a continuous model with a zero-order hold (eq. 25).

    Exact for piecewise-constant inputs: ``Ad = e^{A Ts}``, ``Bd = int_0^Ts e^{A s} ds B``,
    computed with one matrix exponential of the augmented matrix ``[[A, B], [0, 0]]``.

    Parameters
    ----------
    sys : StateSpace
        A continuous model (``dt = 0``).
    Ts : float
        Sampling period, s (> 0).
    method : {"zoh"}
        Discretisation method; only the zero-order hold is provided.

    Returns
    -------
    StateSpace
        The discrete model ``(Ad, Bd, C, D)`` with ``dt = Ts``.

    Raises
    ------
    ValueError
        Another method, a discrete model, or a non-positive ``Ts``.
    """
    if method != "zoh":
        raise ValueError(f"unknown discretisation method {method!r}; only 'zoh' is provided")
    if not sys.isctime():
        raise ValueError("c2d needs a continuous-time model (dt = 0)")
    if not Ts > 0:
        raise ValueError(f"sampling period Ts must be positive, got {Ts!r}")
    Ad, Bd = zoh_pair(sys.A, sys.B, Ts)
    return StateSpace(Ad, Bd, sys.C.copy(), sys.D.copy(), float(Ts))


@dataclass(frozen=True)
class LinearModel(StateSpace):
    """The linearised CDPR of eq. 22-24, with its physical matrices.

    Made by :func:`linearize` (continuous) and :meth:`c2d` (discrete, same physical
    matrices). State ``[dx, dxdot]`` (m, rad, m/s, rad/s), input the valve commands ``u``
    (0 or 1), output ``dx``.

    Parameters
    ----------
    A : ndarray, shape (2 n, 2 n)
        ``[[0, I], [-M^-1 K_x, -M^-1 D_x]]`` (continuous) or ``Ad`` (discrete).
    B : ndarray, shape (2 n, n_a)
        ``[[0], [M^-1 W_ax]]`` (continuous) or ``Bd`` (discrete).
    C : ndarray, shape (n, 2 n)
        ``[I, 0]``: the output is the pose deviation.
    D : ndarray, shape (n, n_a)
        Zero.
    dt : float
        0 (continuous) or the sampling period, s.
    M : ndarray, shape (n, n)
        Mass matrix at x_e (kg, kg m^2).
    K_x : ndarray, shape (n, n)
        Stiffness matrix at x_e (N/m, N/rad, N m/m, N m/rad).
    D_x : ndarray, shape (n, n)
        Linearised cable damping (N s/m ...; zero unless ``cable_damping``).
    W_ax : ndarray, shape (n, n_a)
        Generalised force of each open valve (N, N m), eq. 12 / 30-31.
    x_e : ndarray, shape (n,)
        Equilibrium pose the model is linearised about (m, rad).
    """

    M: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    K_x: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    D_x: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    W_ax: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    x_e: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def c2d(self, Ts: float, method: str = "zoh") -> LinearModel:
        """Zero-order-hold discretisation (eq. 25), keeping the physical matrices.

        Parameters
        ----------
        Ts : float
            Sampling period, s.
        method : {"zoh"}
            Discretisation method (see :func:`c2d`).

        Returns
        -------
        LinearModel
            The discrete model: ``A``, ``B`` are ``Ad``, ``Bd`` and ``dt = Ts``.
        """
        d = c2d(self, Ts, method)
        return replace(self, A=d.A, B=d.B, dt=d.dt)

    @property
    def Ad(self) -> np.ndarray:
        """Discrete state matrix ``e^{A Ts}`` (a discretised model only), shape (2 n, 2 n)."""
        if self.isctime():
            raise ValueError("Ad is defined for a discretised model: call .c2d(Ts) first")
        return self.A

    @property
    def Bd(self) -> np.ndarray:
        """Discrete input matrix (a discretised model only), shape (2 n, n_a)."""
        if self.isctime():
            raise ValueError("Bd is defined for a discretised model: call .c2d(Ts) first")
        return self.B


def linearize(robot: Robot, cable_damping: bool = False) -> LinearModel:
    """Continuous linear model of ``robot`` about its equilibrium (eq. 22-24).

    Parameters
    ----------
    robot : Robot
        The robot, at its solved equilibrium.
    cable_damping : bool
        Include the linearised cable damping ``D_x`` (the paper neglects it; default off).

    Returns
    -------
    LinearModel
        Continuous (``dt = 0``); discretise it with :meth:`LinearModel.c2d`.
    """
    n = robot.n
    x_e = robot.x_e
    M = mass_matrix(robot, x_e)
    K = stiffness_matrix(robot)
    Dx = damping_matrix(robot) if cable_damping else np.zeros((n, n))
    Wax = W_ax(robot, x_e)
    A, B = continuous_matrices(M, K, Dx, Wax)
    C = np.hstack([np.eye(n), np.zeros((n, n))])
    D = np.zeros((n, robot.n_a))
    return LinearModel(A=A, B=B, C=C, D=D, dt=0.0, M=M, K_x=K, D_x=Dx, W_ax=Wax, x_e=x_e)


def continuous_matrices(M: np.ndarray, K: np.ndarray, D: np.ndarray | None,
                        W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The continuous ``A`` and ``B`` of ``M q'' + D q' + K q = W u`` (eq. 24).

    The one place these matrices are built (the controllers' model, the Kalman filter and
    the fault detector's residual model all read it).

    Parameters
    ----------
    M : ndarray, shape (n, n)
        Mass matrix, kg and kg m^2.
    K : ndarray, shape (n, n)
        Stiffness matrix, N/m and N m/rad.
    D : ndarray, shape (n, n), or None
        Damping matrix, N s/m and N m s/rad (``None``: undamped).
    W : ndarray, shape (n, p)
        Generalised force of each input at unit level, N and N m.

    Returns
    -------
    A : ndarray, shape (2 n, 2 n)
        ``[[0, I], [-M^-1 K, -M^-1 D]]``.
    B : ndarray, shape (2 n, p)
        ``[[0], [M^-1 W]]``.
    """
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    D = np.zeros((n, n)) if D is None else D
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ D]])
    B = np.vstack([np.zeros((n, W.shape[1])), Minv @ W])
    return A, B


def zoh_pair(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order hold over ``h``: ``(e^{A h}, int_0^h e^{A s} ds B)``.

    One matrix exponential of the augmented matrix ``[[A, B], [0, 0]]`` (exact for inputs
    held constant over the step).

    Parameters
    ----------
    A : ndarray, shape (nx, nx)
        Continuous state matrix, 1/s.
    B : ndarray, shape (nx, nu)
        Continuous input matrix.
    h : float
        Step, s.

    Returns
    -------
    Ad : ndarray, shape (nx, nx)
    Bd : ndarray, shape (nx, nu)
    """
    nx, nu = B.shape
    aug = np.zeros((nx + nu, nx + nu))
    aug[:nx, :nx] = A
    aug[:nx, nx:] = B
    E = scipy.linalg.expm(aug * h)
    return E[:nx, :nx], E[:nx, nx:]


def van_loan(A: np.ndarray, GQG: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition and discrete process-noise covariance over ``h`` (Van Loan's method).

    Parameters
    ----------
    A : ndarray, shape (m, m)
        Continuous state matrix, 1/s.
    GQG : ndarray, shape (m, m)
        Continuous noise intensity ``G Q G^T``.
    h : float
        Step, s.

    Returns
    -------
    Phi : ndarray, shape (m, m)
        ``e^{A h}``.
    Qd : ndarray, shape (m, m)
        ``int_0^h e^{A s} G Q G^T e^{A^T s} ds`` (symmetrised).
    """
    m = A.shape[0]
    M = np.zeros((2 * m, 2 * m))
    M[:m, :m] = -A
    M[:m, m:] = GQG
    M[m:, m:] = A.T
    E = scipy.linalg.expm(M * h)
    Phi = E[m:, m:].T
    Qd = Phi @ E[:m, m:]
    return Phi, 0.5 * (Qd + Qd.T)


#: Largest relative residual of an accepted Riccati solution (``filter_riccati``).
RICCATI_RTOL = 1e-6
#: Largest spectral radius of an accepted solution's error dynamics, per sensor period: an
#: error that decays slower than ``1e-8`` per period (a time constant of 6 days at 200 Hz)
#: is not decaying (scipy's unbalanced solve can return such a solution, with a huge ``P``,
#: where no stabilizing one exists).
RICCATI_RHO_MAX = 1.0 - 1e-8


def filter_riccati(Phi: np.ndarray, H: np.ndarray, Q: np.ndarray,
                   R: np.ndarray) -> np.ndarray:
    """Steady-state prior covariance of a Kalman filter: the discrete algebraic Riccati
    equation ``P = Phi P Phi' - Phi P H' (H P H' + R)^-1 H P Phi' + Q``.

    :func:`scipy.linalg.solve_discrete_are` is run with and without its balancing and the
    solution with the smaller residual is kept. The balancing can fail on an ill-conditioned
    pair (a near-perfect sensor against a slow random walk) with one BLAS and not another
    (single- against multi-threaded OpenBLAS): without it the same equation solves to a
    residual near rounding.

    Parameters
    ----------
    Phi : ndarray, shape (m, m)
        Transition over one sensor period.
    H : ndarray, shape (p, m)
        Measurement matrix.
    Q : ndarray, shape (m, m)
        Process-noise covariance over one period.
    R : ndarray, shape (p, p)
        Measurement-noise covariance.

    Returns
    -------
    ndarray, shape (m, m)
        ``P``, symmetric positive semi-definite: the stabilizing solution (the error dynamics
        ``Phi (I - K H)`` have every eigenvalue inside the unit circle, by at least
        ``1 - RICCATI_RHO_MAX``).

    Raises
    ------
    numpy.linalg.LinAlgError
        When neither solve gives a stabilizing solution whose residual is below
        ``RICCATI_RTOL`` (relative to ``|P| + |Q|``); the message carries the reasons.
    """
    best, reasons = None, []
    for balanced in (True, False):
        try:
            P = scipy.linalg.solve_discrete_are(Phi.T, H.T, Q, R, balanced=balanced)
            P = 0.5 * (P + P.T)
            PH = P @ H.T
            rhs = Phi @ (P - PH @ np.linalg.solve(H @ PH + R, PH.T)) @ Phi.T + Q
            scale = np.abs(P).max() + np.abs(Q).max()
            res = float(np.abs(P - rhs).max() / scale) if np.all(np.isfinite(P)) else np.inf
            # the stabilizing solution: the filter's error dynamics Phi (I - K H) are stable
            closed = (Phi - Phi @ PH @ np.linalg.solve(H @ PH + R, H) if np.isfinite(res)
                      else None)
            rho = np.inf if closed is None else float(np.abs(np.linalg.eigvals(closed)).max())
        except (np.linalg.LinAlgError, ValueError) as err:
            reasons.append(str(err))
            continue
        if res > RICCATI_RTOL:
            reasons.append(f"a solution with relative residual {res:.1e}")
        elif not rho <= RICCATI_RHO_MAX:
            reasons.append(f"a solution that leaves the error undamped (|eig| = {rho:.9f})")
        elif best is None or res < best[0]:
            best = (res, P)
    if best is None:
        raise np.linalg.LinAlgError("; ".join(reasons))
    return best[1]


def modal_analysis(M: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undamped natural frequencies and mode shapes of ``M q'' + K q = 0``.

    Parameters
    ----------
    M : ndarray, shape (n, n)
        Mass matrix (kg, kg m^2), symmetric positive definite.
    K : ndarray, shape (n, n)
        Stiffness matrix (its symmetric part is used).

    Returns
    -------
    frequencies : ndarray, shape (n,)
        Natural frequencies, Hz, ascending.
    modes : ndarray, shape (n, n)
        Mode shapes in columns, mass-normalised (``modes.T @ M @ modes = I``).
    """
    Ks = 0.5 * (K + K.T)
    w2, modes = scipy.linalg.eigh(Ks, M)
    return np.sqrt(np.maximum(w2, 0.0)) / (2 * np.pi), modes
