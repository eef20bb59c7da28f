"""Fault detection and isolation of the valves, from what the controller sees.

A valve fault changes the thrust the platform gets against what the valve was commanded:
*loss* (stuck closed, degraded, intermittent: ``-alpha`` times the thrust while commanded
open) or *extra* thrust (stuck open: ``+beta`` times it while commanded closed). Each of these
``2 n_a`` hypotheses has a known **signature** in the residual the controller side computes:

* with the exact state, the one-step residual ``x(t_k) - f(x(t_{k-1}), commands)`` of the
  nominal nonlinear model (the robot the controller knows), driven by the commanded valve
  intervals: a fault shows as the linear response to the missing or extra thrust;
* with a Kalman filter, its innovations, whose response to the missing or extra thrust is
  propagated through the filter's own error dynamics (signature filters).

A generalised likelihood ratio test (windowed, two staggered windows) estimates the fault
size of every hypothesis by least squares and compares ``(s' S^-1 r)^2 / (s' S^-1 s)`` with
the chi-square(1) quantile of a false-alarm probability per test (the threshold comes from
the noise model: the sensor noise and the filter's process noise; the residuals are rescaled
by a slow running estimate of their normalised variance, which absorbs model errors). A
hypothesis that passes ``persistence`` times in a row with a plausible size is declared: the
valve is isolated, classified (stuck closed / degraded with its remaining thrust / stuck
open), and -- with ``reconfigure`` -- every controller and the filter are told.

What cannot be told: a fault that began before the tests (a Kalman filter is tested only once
it has converged or resynchronised, and not during ``holdoff``) while the filter was still
learning the robot's rest-pose offset. The filter has then learnt the fault's mean thrust
error as part of the offset, and what remains is the same for a valve stuck closed and one
stuck open; such a valve is declared ``"failed"`` and is no longer used (``learn_time``).
When the filter, once converged, resynchronises (it lost track: a kick, or a fault's first
frames), every test window starts again: the residuals before describe errors it no longer
has, and a kick would otherwise read as a stuck-open valve. With ``start_error``, each window
also estimates the filter's motion error at its start, jointly with the fault sizes (a
nuisance parameter of the GLR). With ``damping_error``, the detector learns the robot's cable
damping against the model's from the run's residuals, tests the residuals corrected by it,
and estimates what remains of it in each window jointly with the fault sizes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from . import _kernels
from . import settings as chk
from .actuators import ActuatorBelief, ValveHealth
from .robot import Robot
from .settings import Settings
from .valves import ValveDriver

if TYPE_CHECKING:  # pragma: no cover
    from .estimation import Innovation

__all__ = ["Detection", "FaultDetectionSettings", "FaultDetector", "FaultMonitor",
           "InnovationMonitor", "ResidualMonitor", "make_monitor"]

#: Samples over which the exact-state residual's mean is first averaged (then it follows
#: with the time constant ``bias_time``).
BIAS_START = 10

#: Largest fault size a hypothesis may explain (fraction of T_max): beyond it the hypothesis
#: is not plausible (its signature is too weak for what it would have to explain).
MAX_SIZE = 1.5

#: Longest external impulse (a kick) the detector tells apart from a valve fault, s: an
#: unknown wrench acting from its onset for at most this long.
IMPULSE_MAX = 0.06

#: A residual whose normalised square exceeds the chi-square quantile of this probability
#: (per residual) makes the impulse a rival of the valve hypotheses in each window
#: (``kick_rival = "significance"``; :data:`IMPULSE_SPIKE_FIT` with ``"fit"``).
IMPULSE_SPIKE = 1e-4
#: :data:`IMPULSE_SPIKE` with ``kick_rival = "fit"``: a smaller kick makes the impulse a rival.
IMPULSE_SPIKE_FIT = 1e-2

#: The ways an unknown impulse can rival the valve hypotheses (``kick_rival``).
KICK_RIVALS = ("significance", "fit")

#: How long before the residual spike that reveals it an impulse may have begun, s (the
#: filter takes a while to show a short kick; the onset is the most significant one from
#: this long before the spike on).
IMPULSE_LEAD = 0.1


@dataclass(frozen=True, eq=False)
class FaultDetectionSettings(Settings):
    """Valve fault detection, isolation and reconfiguration (scenario section ``[fdi]``).

    Parameters
    ----------
    detect : bool
        Run the detector (default true).
    reconfigure : bool
        Tell the controllers and the estimator what was found (default true).
    window : float
        Length of the test windows, s.
    false_alarm : float
        Probability that one test on fault-free data passes, per window and hypothesis.
    persistence : int
        Consecutive passing tests before a fault is declared.
    min_loss : float
        Smallest thrust loss (fraction of T_max) declared a fault.
    failed_above : float
        A larger loss is a stuck-closed valve (no longer used); a smaller one a degraded valve.
    min_extra : float
        Smallest extra thrust (fraction of T_max while commanded closed) declared stuck open.
    bias_time : float
        Time constant of the running mean removed from the exact-state residual, s: a robot
        as built differs from the model by a nearly constant force (its rest-pose offset),
        which must not read as a stuck-open valve.
    margin : float
        Isolation margin: the best plausible hypothesis must beat every other one whose
        estimated size is positive (whatever its magnitude; the other kind on the same valve
        included) by this much in the test statistic (chi-square units) before it is declared.
    windows : int
        Number of staggered test windows (their starts are ``window / windows`` apart, so
        that one of them starts soon after any fault onset).
    holdoff : float
        With a Kalman filter, no test during the first ``holdoff`` seconds of a run nor before
        its covariance has first converged to the steady one or it has resynchronised after
        losing track (its innovations are not white before); with any estimator, none for
        ``holdoff`` seconds after a declaration (the estimator settles on its new valve
        model), s.
    start_error : bool
        With a Kalman filter: estimate the error of its motion estimate (pose, velocity) at
        each window's start jointly with every fault size, the fault's signature projected
        off the span of that error's responses (default false). It removes most false alarms
        after kicks and fast transients, while the filter's error exceeds its steady
        covariance, and costs the detection of weak faults under controllers that open a
        valve only for short pulses (measured in the manual's fault-detector page: with
        ``window = 0.3``, no false alarm of MPC and MPC-ws in 5.3 min each where the same
        windows without it had 4 and 5; degraded valves found within 1 s under PWM and ST in
        55 and 36 % of the runs, against 64 and 55 % with the same windows without it and 91
        and 82 % with the defaults, of 11 degraded runs each). The impulse rival is tested
        on the plain statistics. Not used with the exact state.
    damping_error : float
        Prior standard deviation of the robot's cable damping against the model's, as a
        fraction of it (1.0: the robot may damp twice or not at all as much); 0 (the
        default): not estimated. With it, the detector learns the damping's scale error
        ``delta`` over the run (from the start, with either residual: the residuals' fit to
        their response to the force ``-delta D_x v``, ``D_x`` the nominal robot's
        linearised cable damping, ``v`` the rates; memory ``model_memory``), tests the
        residuals corrected by the learnt error's response, and estimates what remains of it
        in each window jointly with every fault size and the unknown impulse, with the
        learnt estimate's information as prior. Cable damping is the least known parameter
        of a robot as built, and its error is a force that follows the velocity, as a
        damping controller's firing does: in the false-alarm campaign's runs (the robot
        damps 1.5 times as much as its model) it was the force behind most of the MPCs'
        false alarms after kicks. It costs stuck-open detection time and the detection of
        degraded valves under the MPCs (measured in the manual's fault-detector page).
    model_memory : float
        Time constant of the exponential memory of the learnt damping error, s.
    learn_time : float or None
        With a Kalman filter that learns the rest-pose offset: for this long after the tests
        begin, a declared valve is ``"failed"`` (kind unknown) rather than stuck closed,
        degraded or stuck open, s. Default (``None``): the time the filter takes to learn
        95 % of a constant force (:meth:`KalmanFilter.learning_time
        <cdpr_damping.estimation.KalmanFilter.learning_time>`). A fault that began
        before the tests, while the filter was still learning the robot's offset, has had its
        mean thrust error learnt as part of that offset; what is left, the thrust error's
        variation with the commands, is the same for a valve that gives nothing when open
        and one that gives thrust when closed. The valve is then not used again, which is safe
        under both: a stuck-open valve's thrust is learnt as part of the offset. After a
        ``"failed"`` declaration every later one is ``"failed"`` too (the offset may hold
        other valves' faults as old, whose remainder reads as either kind). Not used with
        the exact state nor with a filter without the offset state.
    kick_rival : {"significance", "fit"}
        When the unknown impulse (a kick) rules out a valve hypothesis in a window.
        ``"significance"`` (the default): when the impulse is at least as significant (its
        chi-square tail with its degrees of freedom, corrected for the onset search, against
        the valve's with one), from a residual spike (:data:`IMPULSE_SPIKE`) on.
        ``"fit"``: also when it fits at least as well (its statistic, the best over the
        onsets, at least the valve's), from a smaller spike (:data:`IMPULSE_SPIKE_FIT`) on.
        A short kick along a valve's thrust fits that valve's fault with one parameter
        where the impulse needs several, so by significance the valve wins; by fit it wins
        only once the residual outlasts what an impulse of at most :data:`IMPULSE_MAX`
        explains (a valve fault persists, a kick ends). Measured in the manual's
        fault-detector page (the robot with its damping calibrated).
    """

    detect: bool = True
    reconfigure: bool = True
    window: float = 0.1
    false_alarm: float = 1e-9
    persistence: int = 3
    min_loss: float = 0.5
    failed_above: float = 0.7
    min_extra: float = 0.5
    bias_time: float = 1.0
    margin: float = 10.0
    windows: int = 4
    holdoff: float = 0.3
    start_error: bool = False
    damping_error: float = 0.0
    model_memory: float = 20.0
    learn_time: float | None = None
    kick_rival: str = "significance"

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "kick_rival", chk.choice(self.kick_rival, "kick_rival", KICK_RIVALS))
        for name in ("detect", "reconfigure", "start_error"):
            set_(self, name, chk.boolean(getattr(self, name), name))
        set_(self, "window", chk.number(self.window, "window", low=0.0, low_open=True,
                                        high=10.0))
        set_(self, "false_alarm", chk.number(self.false_alarm, "false_alarm", low=0.0,
                                             low_open=True, high=0.1))
        set_(self, "persistence", chk.integer(self.persistence, "persistence", low=1))
        set_(self, "holdoff", chk.number(self.holdoff, "holdoff", low=0.0))
        if self.learn_time is not None:
            set_(self, "learn_time", chk.number(self.learn_time, "learn_time", low=0.0))
        set_(self, "margin", chk.number(self.margin, "margin", low=0.0))
        set_(self, "damping_error", chk.number(self.damping_error, "damping_error", low=0.0,
                                               high=10.0))
        set_(self, "model_memory", chk.number(self.model_memory, "model_memory", low=0.0,
                                              low_open=True))
        set_(self, "bias_time", chk.number(self.bias_time, "bias_time", low=0.0,
                                           low_open=True))
        set_(self, "windows", chk.integer(self.windows, "windows", low=1, high=16))
        for name in ("min_loss", "failed_above", "min_extra"):
            set_(self, name, chk.number(getattr(self, name), name, low=0.0, low_open=True,
                                        high=1.0))

    @property
    def threshold(self) -> float:
        """Test threshold: the chi-square(1) quantile of ``false_alarm``."""
        from scipy.stats import chi2  # here: scipy.stats takes 0.3 s to import

        return float(chi2.isf(self.false_alarm, 1))


@dataclass(frozen=True)
class Detection:
    """A declared fault.

    Attributes
    ----------
    t : float
        Time of the declaration, s.
    valve : int
        Valve number, 1-based.
    kind : str
        ``"stuck_closed"``, ``"degraded"``, ``"stuck_open"`` or ``"failed"`` (a valve found
        before its kind could be told; see ``FaultDetectionSettings.learn_time``).
    size : float
        Estimated thrust loss (stuck closed, degraded) or extra thrust (stuck open), fraction
        of T_max; for ``"failed"``, the size of the winning hypothesis, whose kind ``hypothesis``
        gives.
    statistic : float
        The test statistic at the declaration.
    hypothesis : str
        The hypothesis that won: ``"loss"`` (thrust lost while commanded open), ``"extra"``
        (thrust while commanded closed).
    """

    t: float
    valve: int
    kind: str
    size: float
    statistic: float
    hypothesis: str = "loss"

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly record.

        Returns
        -------
        dict
        """
        return {"t": self.t, "valve": self.valve, "kind": self.kind, "size": self.size,
                "statistic": self.statistic, "hypothesis": self.hypothesis}


def _union(intervals: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The intervals as a set: sorted, overlapping or touching ones merged."""
    out: list[tuple[float, float]] = []
    for s, e in sorted(intervals):
        if out and s <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], e))
        else:
            out.append((s, e))
    return out


def _complement(intervals: list[tuple[float, float]], t_a: float, t_b: float
                ) -> list[tuple[float, float]]:
    """The gaps of ``intervals`` in ``[t_a, t_b]``."""
    out, cur = [], t_a
    for s, e in _union(intervals):
        if s > cur:
            out.append((cur, s))
        cur = max(cur, e)
    if cur < t_b:
        out.append((cur, t_b))
    return out


def _in_range(lam: np.ndarray) -> np.ndarray:
    """Which eigenvalues (last axis) span the numerical range: those above 1e-9 of the
    largest (none when every one is zero)."""
    return lam > 1e-9 * np.maximum(lam.max(axis=-1, keepdims=True), 1e-300)


def _range_basis(B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvectors and eigenvalues of the symmetric PSD ``B`` on its numerical range
    (:func:`_in_range`): ``B^+ = V diag(1 / lam) V'``. Empty when ``B`` is zero."""
    lam, V = np.linalg.eigh(0.5 * (B + B.T))
    keep = _in_range(lam)
    return V[:, keep], lam[keep]


def _log_tail(g: Any, dof: Any) -> np.ndarray:
    """Log tail probability of the chi-square distribution, ``log P(X > g)``, finite where
    scipy's underflows (from ``g`` of about 1500 on): there the leading term of its
    asymptotic series, ``-g/2 + (k/2 - 1) log(g/2) - log Gamma(k/2)`` (relative error about
    ``(k/2 - 1) / (g/2)``), so that large statistics still compare by size."""
    from scipy.special import gammaln
    from scipy.stats import chi2

    g, k = np.broadcast_arrays(np.asarray(g, float), np.asarray(dof, float))
    out = np.asarray(chi2.logsf(g, k), float)
    low = ~np.isfinite(out) & (g > 0)
    if np.any(low):
        gl, kl = g[low], k[low]
        out = out.copy()
        out[low] = -gl / 2 + (kl / 2 - 1) * np.log(gl / 2) - gammaln(kl / 2)
    return out


class _Impulse(NamedTuple):
    """The unknown impulse that best explains a window (:meth:`FaultDetector._impulse_rival`)."""

    log_tail: float    # log tail probability of its statistic, Bonferroni-corrected
    onset: float       # s
    push: np.ndarray   # its wrench in the thrusters' columns (fractions of rated thrust)
    g_max: float       # the largest statistic over the onsets (the best fit)


class _Window:
    """Accumulators of one GLR window for every hypothesis, and of the unknown impulse."""

    def __init__(self, n_h: int, nz: int, n_a: int, n_motion: int, n_model: int = 0,
                 n_onsets: int = 1):
        self.e = np.zeros((n_h, nz))   # signature filter states (prior errors)
        self.A = np.zeros(n_h)         # sum s' S^-1 r
        self.B = np.zeros(n_h)         # sum s' S^-1 s
        self.count = 0
        # the unknown impulse of each onset candidate (the detector's shared signatures): a
        # wrench of any direction (the thrusters' columns span it), over this window
        self.Ai = np.zeros((n_onsets, n_a))
        self.Bi = np.zeros((n_onsets, n_a, n_a))
        self.spike_at: float | None = None  # the first residual spike in this window, s
        self.t_start = np.inf                # when this window began, s
        # nuisances estimated jointly with every fault size: the unknown error of the motion
        # estimate (pose, velocity) at the window's start, propagated through the filter's
        # own error dynamics (not the slow states, such as the learnt offset: an error of
        # those is a nearly constant force, as a valve fault is), then the scale errors of
        # the model (forces that follow the motion)
        self.n_motion = n_motion
        n_nu = n_motion + n_model
        self.e0 = np.zeros((n_nu, nz))
        self.e0[:n_motion, :n_motion] = np.eye(n_motion)
        self.A0 = np.zeros(n_nu)              # sum s0' S^-1 r
        self.B0 = np.zeros((n_nu, n_nu))      # sum s0' S^-1 s0
        self.C0 = np.zeros((n_nu, n_h))       # sum s0' S^-1 s (with every hypothesis)
        # sum s0' S^-1 si over the model-error rows only (the impulse is tested without the
        # motion error at the start: an impulse is one, seen from after it)
        self.C0i = np.zeros((n_model, n_onsets, n_a))

    def clear(self) -> None:
        """Empty accumulators (the window starts again)."""
        self.e[:] = 0.0
        self.A[:] = 0.0
        self.B[:] = 0.0
        self.Ai[:] = 0.0
        self.Bi[:] = 0.0
        self.spike_at = None
        self.t_start = np.inf
        m = self.n_motion
        self.e0[:] = 0.0
        self.e0[:m, :m] = np.eye(m)
        self.A0[:] = 0.0
        self.B0[:] = 0.0
        self.C0[:] = 0.0
        self.C0i[:] = 0.0

    def _nuisance_basis(self, first: int, precision: float) -> np.ndarray | None:
        """``Vk`` with ``Vk Vk' = (B0 + P)^+`` over the nuisance rows from ``first`` on, ``P``
        the prior precision (none for the motion error at the start, ``precision`` for
        the model errors); ``None`` while those rows have no response."""
        B0 = self.B0[first:, first:]
        if not np.any(B0):
            return None
        prior = np.zeros(len(B0))
        prior[max(self.n_motion - first, 0):] = precision
        V, lam = _range_basis(B0 + np.diag(prior))
        return V / np.sqrt(lam)

    def tests(self, precision: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The GLR accumulators of every hypothesis, the nuisances (the motion error at the
        window's start, the model's scale errors) estimated jointly: the fault's signature
        projected off the span of the nuisances' responses.

        Parameters
        ----------
        precision : float
            Prior precision of the model errors (what the detector has learnt of them).

        Returns
        -------
        A, B : ndarray, shape (n_h,)
            ``A - C0' (B0 + P)^+ A0`` and ``B - diag(C0' (B0 + P)^+ C0)``; the plain ``A``,
            ``B`` when there is no nuisance (none chosen, or no response yet: ``B0 = 0``).
        """
        Vk = self._nuisance_basis(0, precision)
        if Vk is None:
            return self.A, self.B
        a0, c0 = Vk.T @ self.A0, Vk.T @ self.C0
        A = self.A - c0.T @ a0
        B = self.B - np.einsum("rh,rh->h", c0, c0)
        return A, np.where(B > 1e-12 * self.B, B, 0.0)

    def impulse_tests(self, precision: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The accumulators of the unknown impulse of every onset candidate, the model errors
        estimated jointly (not the motion error at the start: an impulse is one, seen from
        after it).

        Parameters
        ----------
        precision : float
            Prior precision of the model errors.

        Returns
        -------
        Ai : ndarray, shape (n_onsets, n_a)
        Bi : ndarray, shape (n_onsets, n_a, n_a)
            ``Ai - Ci' (B0m + P)^+ A0m`` and ``Bi - Ci' (B0m + P)^+ Ci`` over the model-error
            rows, per onset; the plain ones when there are none.
        """
        m = self.n_motion
        Vk = self._nuisance_basis(m, precision)
        if Vk is None:
            return self.Ai, self.Bi
        a0 = Vk.T @ self.A0[m:]
        c0 = np.einsum("nr,nka->kra", Vk, self.C0i)   # (n_onsets, rank, n_a)
        return (self.Ai - np.einsum("kra,r->ka", c0, a0),
                self.Bi - np.einsum("kra,krb->kab", c0, c0))


class FaultDetector:
    """Windowed GLR tests of the ``2 n_a`` valve-fault hypotheses on a residual stream.

    Parameters
    ----------
    settings : FaultDetectionSettings
    robot : Robot
        The nominal robot (what the controller side knows).
    driver : ValveDriver
        The told valve model (commanded edges to effective physical intervals).
    propagator : ModalPropagator
        Exact propagation of the linear model the residuals live in (the estimator's
        :class:`~cdpr_damping.estimation.ModalPropagator`).
    nz : int
        Size of that model's state.
    frame_period : float
        Typical time between residuals, s (sets the window length in samples).
    belief : ActuatorBelief, optional
        The controller side's actuator belief: the thrust of each valve under the tank (its
        health is the detector's own :attr:`health`, what it found).
    force_input : ndarray, shape (nz, n), optional
        How a generalised force (N, N m) enters the derivative of the model's state: the
        model errors' forces enter through it (``damping_error``; without it, no model-error
        nuisance).
    motion_error : bool
        Estimate the motion error at each window's start (``start_error``; only the
        monitor of a Kalman filter's innovations asks for it).

    Notes
    -----
    Hypothesis ``h < n_a``: loss on valve ``h``; ``n_a <= h < 2 n_a``: extra thrust on valve
    ``h - n_a``; ``h = 2 n_a``: the same loss on every valve (the supply: an empty tank, a
    regulator or power failure), which several valves failing together look like; it is a
    rival of every single-valve hypothesis (while it fits better, none is declared) and is
    not declared itself.

    Beside the valve hypotheses, each window tests an unknown external impulse (a kick): a
    wrench of any direction for at most :data:`IMPULSE_MAX` from its onset (``rank`` free
    parameters). It is a rival from a residual spike on; its onset is unknown, from
    :data:`IMPULSE_LEAD` before that spike on (every residual interval starts a candidate;
    the most significant one is the rival). A valve
    hypothesis is declared only while it explains the residual better than that impulse
    does, compared by significance (the chi-square tail of each statistic with its degrees
    of freedom), with either residual. An impulse that is significant by itself and that no
    valve faults could give (:meth:`beyond_valves`) is recorded as a kick (:attr:`kicks`);
    the record changes no decision.
    """

    def __init__(self, settings: FaultDetectionSettings, robot: Robot, driver: ValveDriver,
                 propagator: Any, nz: int, frame_period: float,
                 belief: ActuatorBelief | None = None, force_input: np.ndarray | None = None,
                 motion_error: bool = False):
        self.settings = settings
        self.belief = ActuatorBelief(robot.T_max) if belief is None else belief
        self.robot = robot
        self.n_a = robot.n_a
        self.driver = driver
        self.propagator = propagator
        self.nz = nz
        self.n_h = 2 * self.n_a + 1
        self.supply = 2 * self.n_a
        self.length = max(2, int(round(settings.window / frame_period)))
        # a window is tested from a few samples on: one of the staggered windows starts soon
        # after any onset, and its fault-size estimate is not diluted by fault-free samples
        self.min_count = max(3, self.length // max(settings.windows, 1))
        # smallest plausible size of each hypothesis: loss, then extra thrust
        self._lo = np.concatenate([np.full(self.n_a, settings.min_loss),
                                   np.full(self.n_a, settings.min_extra),
                                   [settings.min_loss]])
        self.threshold = settings.threshold
        #: what the detector has found of each valve
        self.health = ValveHealth.nominal(self.n_a)
        self.detections: list[Detection] = []
        # the damping error's force -delta D_x v, through its own propagator; delta learnt over
        # the run (its response, information and fit, with exponential memory)
        self._force_prop: Any = None
        self._damping: np.ndarray | None = None
        if settings.damping_error > 0 and force_input is not None:
            from .estimation import ModalPropagator
            from .statics import damping_matrix

            self._damping = damping_matrix(robot)
            self._force_prop = ModalPropagator(propagator.A, force_input)
        self._model_sig = np.zeros(nz)    # response of a unit damping error (memory: the run)
        self._model_A = self._model_B = 0.0
        self._model_prior = 1.0 / settings.damping_error ** 2 if settings.damping_error else 0.0
        #: the learnt scale error of the cable damping (0.5: the robot damps 1.5 times as much
        #: as the model); 0 when not estimated
        self.damping_estimate = 0.0
        # the unknown impulse's onset candidates: every residual interval starts one (the
        # impulse began within it); each is kept while a window may hold it as a rival (a
        # window is at most two lengths long, its onset up to IMPULSE_LEAD before the spike)
        n_onsets = 2 * self.length + int(np.ceil(IMPULSE_LEAD / frame_period)) + 1
        self._onset = np.full(n_onsets, np.nan)        # onset times, s (NaN: none yet)
        self._onset_e = np.zeros((n_onsets, self.n_a, nz))  # their signature filter states
        self._onset_next = 0                           # the slot the next onset takes
        self._windows = [_Window(self.n_h, nz, self.n_a, 2 * robot.n if motion_error else 0,
                                 0 if self._damping is None else 1, n_onsets)
                         for _ in range(settings.windows)]
        from scipy.stats import chi2  # here: scipy.stats takes 0.3 s to import

        self._chi2 = chi2
        # a residual spike makes the impulse a rival (chi-square of the residual's size)
        self._by_fit = settings.kick_rival == "fit"
        self._spike_p = IMPULSE_SPIKE_FIT if self._by_fit else IMPULSE_SPIKE
        self._spike = {m: float(chi2.isf(self._spike_p, m)) for m in range(1, nz + 1)}
        self._stagger()
        self._passes = np.zeros(self.n_h, dtype=int)
        self._scale = 1.0  # running normalised residual variance (>= 1)
        self._done = np.zeros(self.n_h, dtype=bool)
        self._quiet_until = -np.inf
        # the span of the thrusters' columns (the impulse's wrench lives in it), full rank
        _, sv, Vt = np.linalg.svd(np.asarray(propagator.B, float)[:, : self.n_a],
                                  full_matrices=False)
        self._wrench_rows = (sv[:, None] * Vt)[sv > 1e-9 * sv.max()]
        #: onsets of the kicks found (impulses no valve faults could give), s: what the
        #: detector read as kicks, for the run's record; they change none of its decisions.
        #: Only while the tests run (not during ``holdoff``); what a large kick leaves may be
        #: recorded again if it raises a new spike ``IMPULSE_MAX`` or more after its onset
        self.kicks: list[float] = []
        #: declarations before this time are ``"failed"`` (kind unknown), s; ``inf`` once a
        #: valve has been declared ``"failed"``
        self.kind_known_after = -np.inf

    def restart(self) -> None:
        """Start every test window again: what came before no longer describes the
        residuals (the estimator resynchronised, or now models a declared fault)."""
        self._stagger()
        self._passes[:] = 0

    def _stagger(self) -> None:
        m = len(self._windows)
        for j, w in enumerate(self._windows):
            w.clear()
            w.count = -(j * self.length) // m  # starts spread over one window length

    # -- signatures -------------------------------------------------------------------------
    def _fault_responses(self, t_a: float, t_b: float) -> np.ndarray:
        """Per hypothesis, the response over ``[t_a, t_b)`` to its fault input (unit size),
        shape ``(n_h, nz)``.

        A loss of valve ``i`` is its told thrust missing while it is open; an extra thrust,
        the tank's thrust while it is closed (its open time's complement: the response to
        the whole interval minus that of its open time); the supply, the loss of every valve
        that still gives thrust. The responses are linear in the inputs, so each valve's open
        time is propagated once. A hypothesis with no input (a valve never open, or open
        throughout) has the response zero exactly: no test statistic from rounding."""
        h = t_b - t_a
        U = np.zeros((self.n_h, self.nz))
        levels = self.belief.open_level(self.health)  # a loss removes what the valve gives
        extra = self.belief.stuck_level()             # a valve stuck open gives this
        whole = None
        zero = np.zeros(self.nz)
        n = self.n_a
        for i in range(n):
            if self.health.stuck_open[i]:  # neither a loss while open nor an extra thrust
                continue
            on = self.driver.effective_intervals(i, t_a, t_b)
            R_on = (self.propagator.propagate(zero, h, [(i, s - t_a, e - t_a, 1.0)
                                                        for s, e in on]) if on else None)
            if R_on is not None:
                U[i] = -levels[i] * R_on
            # the open time as a set: intervals that overlap (a close delayed past the next
            # opening) count once in the closed time, the whole interval minus it
            union = _union(on)
            if any(e - s > 1e-12 for s, e in _complement(union, t_a, t_b)):
                if whole is None:
                    whole = self.propagator.column_responses(h, 0.0, h)
                R_set = R_on if len(union) == len(on) else self.propagator.propagate(
                    zero, h, [(i, s - t_a, e - t_a, 1.0) for s, e in union])
                U[n + i] = extra * (whole[i] if R_set is None else whole[i] - R_set)
        give = [i for i in range(n) if self.health.factor[i] > 0]
        if give:
            U[self.supply] = U[give].sum(axis=0)
        return U

    def _impulse_responses(self, t_a: float, t_b: float) -> np.ndarray:
        """Per onset candidate and thruster column, the response over ``[t_a, t_b)`` to a unit
        push over its part within ``IMPULSE_MAX`` of the onset (the basis of the unknown
        impulse's wrench), shape ``(n_onsets, n_a, nz)``."""
        out = np.zeros_like(self._onset_e)
        cache: dict[tuple[float, float], np.ndarray] = {}
        for k, start in enumerate(self._onset):
            if not start <= t_a < start + IMPULSE_MAX:  # (NaN: no onset in this slot)
                continue
            a, b = t_a, min(t_b, start + IMPULSE_MAX)
            key = (a, b)
            if key not in cache:
                cache[key] = self.propagator.column_responses(t_b - t_a, a - t_a,
                                                              b - t_a)[:self.n_a]
            out[k] = cache[key]
        return out

    def _new_onset(self, t_a: float) -> None:
        """An impulse that began within the interval from ``t_a``: the oldest candidate's slot
        is taken, its signature and every window's accumulators of it start again."""
        k = self._onset_next
        self._onset_next = (k + 1) % len(self._onset)
        self._onset[k] = t_a
        self._onset_e[k] = 0.0
        for w in self._windows:
            w.Ai[k] = 0.0
            w.Bi[k] = 0.0
            w.C0i[:, k] = 0.0

    def step(self, t_a: float, t_b: float, r: np.ndarray, S_inv: np.ndarray,
             H: np.ndarray, gain: np.ndarray | None, accepted: bool,
             rates: np.ndarray | None = None, test: bool = True) -> list[Detection]:
        """One residual ``r`` at ``t_b`` (covering ``[t_a, t_b)``); returns a declaration.

        Parameters
        ----------
        t_a, t_b : float
            Previous and current residual times, s.
        r : ndarray, shape (m,)
            Residual (innovation), NaN-free.
        S_inv : ndarray, shape (m, m)
            Inverse of its covariance under no fault.
        H : ndarray, shape (m, nz)
            Map from the model state to the residual.
        gain : ndarray or None
            The filter's gain (the signature filters are corrected with it); ``None`` when
            the state is reset to the truth at each residual (exact state).
        accepted : bool
            Whether the filter took this residual (else its signature filters only predict).
        rates : ndarray, shape (n,), optional
            The platform's mean rates over ``[t_a, t_b)`` (m/s, rad/s): the regressor of the
            damping error (without them, that nuisance gets no response on this interval).
        test : bool
            Test (default); else only learn the damping error from this residual (before the
            tests begin: a Kalman filter not yet converged).

        Returns
        -------
        list of Detection
            The faults declared now (several when the supply hypothesis wins).
        """
        if not self.settings.detect:
            return []
        h = t_b - t_a
        zero = np.zeros(self.nz)
        PhiT = U0 = None  # U0: the damping error's response over the interval (unit error)
        if self._damping is not None and rates is not None:
            PhiT = self.propagator.transition(h).T
            f = -self._damping @ np.asarray(rates, float)
            U0 = self._force_prop.propagate(zero, h, [(j, 0.0, h, float(f[j]))
                                                     for j in range(len(f)) if f[j] != 0.0])
            r = self._learn_damping(r, U0, PhiT, h, S_inv, H, gain, accepted)
        if not test or t_b < self._quiet_until:
            return []
        m = len(r)
        nis = float(r @ S_inv @ r) / m
        if m not in self._spike:  # (not .get(m, default): that evaluates the default)
            self._spike[m] = float(self._chi2.isf(self._spike_p, m))
        spike = nis * m / self._scale > self._spike[m]
        if accepted and np.isfinite(nis):  # slow running scale of the normalised variance
            self._scale = max(1.0, 0.995 * self._scale + 0.005 * min(nis, 25.0))
        # the signature filters are linear: e <- Phi(h) e + (response to the fault input),
        # the same response for every window
        U = self._fault_responses(t_a, t_b)
        if PhiT is None:
            PhiT = self.propagator.transition(h).T
        # the impulse's signatures, one per onset candidate (the same for every window)
        self._new_onset(t_a)
        self._onset_e = self._onset_e @ PhiT + self._impulse_responses(t_a, t_b)
        si = self._onset_e @ H.T                   # (n_onsets, n_a, m)
        Si = si @ S_inv
        SiR = Si @ r
        SiS = np.einsum("kam,kbm->kab", Si, si)
        if gain is None:
            self._onset_e[:] = 0.0
        elif accepted:
            self._onset_e = self._onset_e - si @ gain.T
        for w in self._windows:
            w.count += 1
            if w.count <= 0:
                continue
            if w.count > 2 * self.length:  # restart the window (it is 2 lengths long at most)
                w.clear()
                w.count = 1
            if w.count == 1:
                w.t_start = t_a
            w.e = w.e @ PhiT + U
            s = w.e @ H.T                          # (n_h, m) signatures
            Ss = s @ S_inv
            # a frame the filter rejected still tells about a fault (often it is the fault)
            w.A += Ss @ r
            w.B += np.einsum("hm,hm->h", Ss, s)
            if gain is None:
                w.e[:] = 0.0                       # the state is the truth again
            elif accepted:
                w.e = w.e - s @ gain.T
            if w.e0.shape[0]:  # the nuisances: motion error at the start, model errors
                w.e0 = w.e0 @ PhiT
                if U0 is not None:
                    w.e0[w.n_motion:] += U0
                s0 = w.e0 @ H.T                    # (n_nu, m)
                S0 = s0 @ S_inv
                w.A0 += S0 @ r
                w.B0 += S0 @ s0.T
                w.C0 += S0 @ s.T
                if gain is None:
                    w.e0[:] = 0.0
                elif accepted:
                    w.e0 = w.e0 - s0 @ gain.T
            if w.spike_at is None and spike:
                w.spike_at = t_a  # the impulse was revealed within this interval
            w.Ai += SiR
            w.Bi += SiS
            if w.C0i.shape[0]:  # (model-error rows: S0 was computed above)
                w.C0i += np.einsum("nm,kam->nka", S0[w.n_motion:], si)
        return self._decide(t_b)

    def _learn_damping(self, r: np.ndarray, U0: np.ndarray, PhiT: np.ndarray, h: float,
                       S_inv: np.ndarray, H: np.ndarray, gain: np.ndarray | None,
                       accepted: bool) -> np.ndarray:
        """Learn the damping error from residual ``r`` (``U0``: the response of a unit error
        over the interval) and return ``r`` corrected by the response of what was learnt
        before it (ridge estimate, the prior's precision added)."""
        g = self._model_sig @ PhiT + U0
        sg = H @ g
        delta = self._model_A / (self._model_B + self._model_prior)
        if accepted:
            lam = np.exp(-h / self.settings.model_memory)
            Sg = sg @ S_inv
            self._model_A = lam * self._model_A + float(Sg @ r)
            self._model_B = lam * self._model_B + float(Sg @ sg)
        self.damping_estimate = self._model_A / (self._model_B + self._model_prior)
        if gain is None:
            g = np.zeros(self.nz)
        elif accepted:
            g = g - gain @ sg
        self._model_sig = g
        return r - delta * sg

    def _impulse_rival(self, w: _Window, robust: bool = False) -> _Impulse | None:
        """The unknown impulse that rivals the valves in window ``w`` (the most significant
        onset); ``None`` before a residual spike or while no onset has a response. The
        onsets searched lie within the window (as a valve fault's, whose signature starts
        with it), from ``IMPULSE_LEAD`` before the spike on. The tails are scipy's (the
        tests' own) or, ``robust``, :func:`_log_tail` (finite where scipy's underflow)."""
        if w.spike_at is None:
            return None
        Ai, Bi = w.impulse_tests(self._model_B + self._model_prior)
        live = np.flatnonzero(  # (NaN onsets: none yet, never live)
            self._onset >= max(w.spike_at - IMPULSE_LEAD, w.t_start) - 1e-9)
        lam, V = np.linalg.eigh(0.5 * (Bi[live] + Bi[live].transpose(0, 2, 1)))
        keep = _in_range(lam)                           # each onset's numerical range
        proj = np.einsum("kab,ka->kb", V, Ai[live])
        with np.errstate(divide="ignore", invalid="ignore"):
            g_imp = np.where(keep, proj**2 / lam, 0.0).sum(axis=1) / self._scale
            coef = np.where(keep, proj / lam, 0.0)      # the fit in the eigenbasis
        rank = keep.sum(axis=1)
        ok = rank > 0
        live, g_imp, rank, coef, V = live[ok], g_imp[ok], rank[ok], coef[ok], V[ok]
        if not len(live):
            return None
        logsf = _log_tail(g_imp, rank) if robust else self._chi2.logsf(g_imp, rank)
        k = int(np.argmin(logsf))
        return _Impulse(float(logsf[k]) + float(np.log(len(live))),
                        float(self._onset[live[k]]), V[k] @ coef[k], float(g_imp.max()))

    def _impulse_explains(self, w: _Window, g_valve: float) -> bool:
        """Whether an unknown impulse, of some onset, explains window ``w`` at least as
        significantly as the valve hypothesis of statistic ``g_valve`` (one degree of
        freedom; :meth:`_impulse_rival`), or, with ``kick_rival = "fit"``, at least as
        well (its best statistic over the onsets at least ``g_valve``)."""
        rival = self._impulse_rival(w)
        if rival is None:
            return False
        return (rival.log_tail <= float(self._chi2.logsf(g_valve, 1))
                or (self._by_fit and rival.g_max >= g_valve))

    def _kick(self, t: float) -> _Impulse | None:
        """An impulse that some window finds significant (its tail, :func:`_log_tail`,
        corrected for the onset search, below ``false_alarm``) and that no valve fault could
        give (:meth:`beyond_valves`), and whose onset is ``IMPULSE_MAX`` or more after the
        last kick's (else it is the same kick, or what is left of it); ``t``: now, s."""
        if self.kicks and t < self.kicks[-1] + IMPULSE_MAX:  # (no onset is later than t)
            return None
        log_alpha = float(np.log(self.settings.false_alarm))
        for w in self._windows:
            if w.count < self.min_count or w.spike_at is None:
                continue
            rival = self._impulse_rival(w, robust=True)
            if (rival is not None and rival.log_tail <= log_alpha
                    and (not self.kicks or rival.onset >= self.kicks[-1] + IMPULSE_MAX)
                    and self.beyond_valves(rival.push)):
                return rival
        return None

    def beyond_valves(self, push: np.ndarray) -> bool:
        """Whether no valve faults could give the wrench of ``push``: every way of writing it
        in the thrusters' columns needs more than ``MAX_SIZE`` of some valve's rated thrust
        (a linear programme: the smallest largest share).

        Parameters
        ----------
        push : ndarray, shape (n_a,)
            A wrench in the thrusters' columns (fractions of each valve's rated thrust).

        Returns
        -------
        bool
        """
        G = self._wrench_rows
        n_a = self.n_a
        least = np.linalg.lstsq(G, G @ push, rcond=None)[0]  # one way of writing it
        if np.abs(least).max() <= MAX_SIZE:
            return False
        from scipy.optimize import linprog  # here: rarely needed, slow to import

        # min s over (u, s): G u = G push, -s <= u_i <= s
        eye = np.eye(n_a)
        res = linprog(np.r_[np.zeros(n_a), 1.0],
                      A_ub=np.block([[eye, -np.ones((n_a, 1))], [-eye, -np.ones((n_a, 1))]]),
                      b_ub=np.zeros(2 * n_a), A_eq=np.c_[G, np.zeros(len(G))], b_eq=G @ push,
                      bounds=[(None, None)] * n_a + [(0.0, None)], method="highs")
        return bool(res.status == 0 and res.x[-1] > MAX_SIZE)

    def _decide(self, t_b: float) -> list[Detection]:
        """The tests of every window at ``t_b``: the faults declared (none: empty)."""
        kick = self._kick(t_b)
        if kick is not None:  # recorded only
            self.kicks.append(kick.onset)
        best, g_best, size_best, w_best = -1, 0.0, 0.0, None
        # best statistic of each hypothesis over the windows, whatever the magnitude of its
        # size (not its sign: a negative loss or extra thrust is impossible): a hypothesis
        # that fits better, even with an implausibly large size (e.g. a fault that began
        # before the windows did), means the data do not isolate the plausible one yet
        g_all = np.zeros(self.n_h)
        for w in self._windows:
            if w.count < self.min_count:
                continue
            # what remains of the learnt damping error: its information so far as prior
            A, B = w.tests(self._model_B + self._model_prior)
            with np.errstate(divide="ignore", invalid="ignore"):
                size = np.where(B > 0, A / B, 0.0)
                g = np.where(B > 0, A**2 / B, 0.0) / self._scale
            g[self._done] = 0.0
            g_all = np.maximum(g_all, np.where(size > 0, g, 0.0))
            plausible = (size >= self._lo) & (size <= MAX_SIZE)
            g = np.where(plausible, g, 0.0)
            k = int(np.argmax(g))
            if g[k] > g_best:
                best, g_best, size_best, w_best = k, float(g[k]), float(size[k]), w
        if best < 0 or g_best <= self.threshold:
            self._passes[:] = 0
            return []
        if w_best is not None and self._impulse_explains(w_best, g_best):
            self._passes[:] = 0  # an external impulse (a kick), not a valve
            return []
        # every other hypothesis is a rival, the other kind on the same valve too: with a
        # filter that learns a constant force, a loss while open and an extra thrust while
        # closed differ by a constant and are told apart only by the command pattern
        rival = float(np.max(np.delete(g_all, best), initial=0.0))
        if g_best - rival < self.settings.margin:  # not isolated yet
            self._passes[:] = 0
            return []
        self._passes[[k for k in range(self.n_h) if k != best]] = 0
        self._passes[best] += 1
        if self._passes[best] < self.settings.persistence:
            return []
        if best == self.supply:
            # every valve losing thrust at once (several valves failed, an empty supply) fits
            # better than any single valve: no single-valve declaration is isolated. It is not
            # declared itself: in the false-alarm campaign a kick read as a supply loss took
            # every valve of an MPC run away, a worse error than none
            self._passes[:] = 0
            return []
        return [self._declare(t_b, best, size_best, g_best)]

    def _after_declaring(self, t: float) -> None:
        self.restart()  # the model now includes the fault: start again, after a pause in
        # which the estimator settles with its new valve model
        self._quiet_until = t + self.settings.holdoff

    def _declare(self, t: float, k: int, size: float, g: float, hypothesis: str = "",
                 restart: bool = True) -> Detection:
        i = k % self.n_a
        s = self.settings
        if t < self.kind_known_after:
            kind = "failed"
            self.health.factor[i] = 0.0
            self._done[[i, i + self.n_a]] = True
            # a fault that predates the tests was found: the filter's offset holds its mean
            # thrust error, and may hold that of other valves' faults as old (several valves
            # failing together); what is left of one of those, found later, reads as either
            # kind (all four stuck closed from 0.2 s read as T3 stuck open at 2.4 s): every
            # later declaration is "failed" too
            self.kind_known_after = np.inf
        elif k < self.n_a:
            # the thrust left after this loss (on top of earlier ones); little left: failed
            remaining = self.health.factor[i] * max(0.0, 1.0 - size)
            kind = "stuck_closed" if remaining <= 1.0 - s.failed_above else "degraded"
            self.health.factor[i] = 0.0 if kind == "stuck_closed" else remaining
            if kind == "stuck_closed":  # a degraded valve stays under test (it may be worse)
                self._done[[k, i + self.n_a]] = True
        else:
            kind = "stuck_open"
            self.health.stuck_open[i] = True
            self._done[[i, k]] = True
        det = Detection(float(t), i + 1, kind, size, g,
                        hypothesis or ("loss" if k < self.n_a else "extra"))
        self.detections.append(det)
        if restart:
            self._after_declaring(t)
        return det


class NominalPredictor:
    """One-step prediction of the nominal nonlinear plant under the told valve intervals
    (the exact-state residual of :class:`FaultDetector`).

    Parameters
    ----------
    robot : Robot
        The nominal robot.
    h : float
        Largest RK4 step, s.
    """

    def __init__(self, robot: Robot, h: float = 1e-3):
        self.robot = robot
        self.h = h
        self.P = _kernels.pack_params(
            robot.kind, robot.mass, robot.inertia_body, robot.gravity, robot.anchors,
            robot.attachments, robot.k_s, robot.l2, robot.f_c, robot.thruster_positions,
            robot.thruster_directions)
        self._out = np.zeros((0, 2 * robot.n))
        self._acc = np.zeros((0, robot.n))

    def predict(self, state: np.ndarray, t_a: float, t_b: float, driver: ValveDriver,
                belief: ActuatorBelief, health: ValveHealth) -> np.ndarray:
        """Absolute state at ``t_b`` from ``state`` at ``t_a``.

        Parameters
        ----------
        state : ndarray, shape (2 n,)
            Absolute state at ``t_a``.
        t_a, t_b : float
            Interval, s.
        driver : ValveDriver
            The told valve model.
        belief : ActuatorBelief
            The thrust of each valve (rated thrust, tank).
        health : ValveHealth
            What is believed of the valves' health.

        Returns
        -------
        ndarray
        """
        n_a = self.robot.n_a
        on = [driver.effective_intervals(i, t_a, t_b) for i in range(n_a)]
        cuts = sorted({t_a, t_b, *[x for iv in on for se in iv for x in se]})
        s = np.array(state, dtype=float)
        zeros = np.zeros(n_a)
        ext = np.zeros(self.robot.n)
        T = np.ascontiguousarray(belief.T_rated)
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            if b - a <= 1e-13:
                continue
            mid = 0.5 * (a + b)
            u = belief.input_levels(np.array([any(x <= mid < y for x, y in on[i])
                                              for i in range(n_a)], dtype=bool), health)
            _kernels.rk4_span(self.P, s, a, b, self.h, u, zeros, u, zeros, T, ext, 1.0e9, 0,
                              self._out, self._acc)
        return s


class FaultMonitor:
    """What every fault monitor offers the controller side (see :func:`make_monitor`).

    Subclasses differ by what they watch: :class:`ResidualMonitor` the exact state's one-step
    residual, :class:`InnovationMonitor` a Kalman filter's innovations.

    Attributes
    ----------
    detector : FaultDetector
        The GLR tests.
    detections : list of Detection
        Every fault declared so far.
    """

    detector: FaultDetector

    def __init__(self) -> None:
        self.detections: list[Detection] = []

    @property
    def health(self) -> ValveHealth:
        """What the monitor has found of the valves."""
        return self.detector.health

    def command(self, t_now: float, t_start: float, Ts: float, cmd: Any) -> None:
        """Record a period's command (default: nothing; the filter records its own).

        Parameters
        ----------
        t_now, t_start, Ts : float
            Time of the command, start of its period, period (s).
        cmd : ValveCommand
        """

    def observe(self, t: float, state: np.ndarray | None,
                innovations: list[Innovation]) -> list[Detection]:
        """One controller sample: the true state and the estimator's new innovations.

        Parameters
        ----------
        t : float
            Sample time, s.
        state : ndarray or None
            The true absolute state (what an exact-state estimator hands on).
        innovations : list of Innovation
            What the estimator's update returned at this sample.

        Returns
        -------
        list of Detection
            The faults declared at this sample.
        """
        raise NotImplementedError

    def _found(self, found: list[Detection], out: list[Detection]) -> None:
        out.extend(found)
        self.detections.extend(found)


class InnovationMonitor(FaultMonitor):
    """Tests a Kalman filter's innovations (signature filters through the filter's error
    dynamics).

    Parameters
    ----------
    settings : FaultDetectionSettings
    robot : Robot
        The nominal robot.
    estimator : KalmanFilter
        The filter whose innovations are tested (its told valve model, propagator, state size,
        sensor period and learning time are read, once).
    belief : ActuatorBelief
        The controller side's actuator belief.
    """

    def __init__(self, settings: FaultDetectionSettings, robot: Robot, estimator: Any,
                 belief: ActuatorBelief):
        super().__init__()
        self.settings = settings
        force_input = np.zeros((estimator.nz, robot.n))
        force_input[: estimator.nx] = estimator.Ex  # a force enters the rates through M^-1
        self.detector = FaultDetector(settings, robot, estimator.driver, estimator.prop,
                                      estimator.nz, estimator.period, belief, force_input,
                                      motion_error=settings.start_error)
        self._has_offset = "offset" in estimator.slices
        self._learning_time = estimator.learning_time
        self._testing = False
        self._t_seen: float | None = None
        self._resyncs = 0

    def observe(self, t: float, state: np.ndarray | None,
                innovations: list[Innovation]) -> list[Detection]:
        """Test the filter's new innovations.

        Parameters
        ----------
        t : float
            Sample time, s (unused: the innovations carry their times).
        state : ndarray or None
            Unused.
        innovations : list of Innovation

        Returns
        -------
        list of Detection
        """
        out: list[Detection] = []
        for inn in innovations:
            self._found(self._frame(inn), out)
        return out

    def _frame(self, inn: Innovation) -> list[Detection]:
        t_prev, t = inn.t_prev, inn.t
        if t <= t_prev:
            return []
        # the signature filters cover every interval, also those of lost frames (the filter
        # then only predicted: no innovation)
        t_prev, self._t_seen = (t_prev if self._t_seen is None else self._t_seen), t
        if t < self.settings.holdoff or not (inn.converged or inn.resyncs):
            # not before the filter has first converged or resynchronised (the model errors
            # are learnt from the start)
            self.detector.step(t_prev, t, inn.nu, inn.S_inv, inn.H, inn.gain, inn.accepted,
                               inn.rates, test=False)
            return []
        if not self._testing:
            self._testing = True
            if self._has_offset:
                learn = self.settings.learn_time
                if learn is None:
                    learn = self._learning_time("offset")
                self.detector.kind_known_after = t + learn
        if inn.resyncs != self._resyncs:
            # the converged filter lost track (a kick, a fault) and took this frame with a
            # fresh uncertainty of the motion: the residuals before it describe errors it no
            # longer has. A kick would otherwise read as a stuck-open valve; a fault that
            # persists shows again in the new windows. (Before it has converged, a resync is
            # part of the filter's start and the windows go on.)
            self._resyncs = inn.resyncs
            if inn.converged:
                self.detector.restart()
        nu = inn.nu
        if not inn.accepted and inn.rejected_in_a_row <= 1:
            nu = np.zeros_like(nu)  # an isolated rejected frame is an outlier: no evidence
        return self.detector.step(t_prev, t, nu, inn.S_inv, inn.H, inn.gain, inn.accepted,
                                  inn.rates)


class ResidualMonitor(FaultMonitor):
    """Tests the one-step residual of the nominal nonlinear model on the exact state, at
    every controller sample.

    Parameters
    ----------
    settings : FaultDetectionSettings
    robot : Robot
        The nominal robot.
    model : LinearModel
        Its linear model.
    told : ValveSettings
        The valves as the controllers are told.
    belief : ActuatorBelief
        The controller side's actuator belief (the thrust of each valve).
    process_noise : ndarray, shape (n,)
        The estimator's process noise (N/sqrt(Hz)): the residual's covariance.
    Ts : float
        Controller period, s.
    h : float
        RK4 step of the one-step prediction, s.
    """

    def __init__(self, settings: FaultDetectionSettings, robot: Robot, model: Any, told: Any,
                 belief: ActuatorBelief, process_noise: np.ndarray, Ts: float,
                 h: float = 1e-3):
        from .estimation import ModalPropagator
        from .linear import continuous_matrices, van_loan
        from .statics import damping_matrix

        super().__init__()
        self.settings = settings
        self.belief = belief
        n = robot.n
        A, B = continuous_matrices(model.M, model.K_x, damping_matrix(robot), model.W_ax)
        Minv = np.linalg.inv(model.M)
        self.driver = ValveDriver(robot.n_a, told)
        self.predictor = NominalPredictor(robot, h)
        prop = ModalPropagator(A, B)
        G = np.vstack([np.zeros((n, n)), Minv])
        q = np.asarray(process_noise, float) ** 2
        _, Qd = van_loan(A, G @ np.diag(q) @ G.T, Ts)
        floor = np.concatenate([np.full(n, 1e-9), np.full(n, 1e-7)]) ** 2
        self.S_inv = np.linalg.inv(Qd + np.diag(floor))
        self.H = np.eye(2 * n)
        self.detector = FaultDetector(settings, robot, self.driver, prop, 2 * n, Ts, belief, G)
        self._last: tuple[float, np.ndarray] | None = None
        self._bias = np.zeros(2 * n)  # running mean of the residual (the model's offset)
        self._seen = 0
        self._alpha = Ts / settings.bias_time

    def command(self, t_now: float, t_start: float, Ts: float, cmd: Any) -> None:
        """Record a period's command through the told valve model.

        Parameters
        ----------
        t_now, t_start, Ts : float
            Time of the command, start of its period, period (s).
        cmd : ValveCommand
        """
        self.driver.command(t_now, t_start, Ts, cmd)

    def observe(self, t: float, state: np.ndarray | None,
                innovations: list[Innovation]) -> list[Detection]:
        """Test the residual of the true absolute state at a controller sample.

        Parameters
        ----------
        t : float
            Sample time, s.
        state : ndarray
            The true absolute state ``[x, xdot]``.
        innovations : list of Innovation
            Unused.

        Returns
        -------
        list of Detection
        """
        out: list[Detection] = []
        if not self.settings.detect:
            return out
        if self._last is not None:
            t0, s0 = self._last
            pred = self.predictor.predict(s0, t0, t, self.driver, self.belief, self.health)
            r = state - pred
            self._seen += 1
            # a running mean over the first samples, then a slow exponential one (a fault
            # must not be absorbed before it is tested)
            alpha = 1.0 / self._seen if self._seen <= BIAS_START else self._alpha
            self._bias += alpha * (r - self._bias)
            n = self.detector.robot.n
            rates = 0.5 * (s0[n:] + np.asarray(state, float)[n:])
            self._found(self.detector.step(t0, t, r - self._bias if self._seen > 1 else 0 * r,
                                           self.S_inv, self.H, None, True, rates), out)
        self._last = (t, np.array(state, float))
        return out


def make_monitor(settings: FaultDetectionSettings, robot: Robot, model: Any, told: Any,
                 estimator: Any, belief: ActuatorBelief, process_noise: np.ndarray,
                 Ts: float, h: float = 1e-3) -> FaultMonitor:
    """The fault monitor for ``estimator``: its innovations if it gives any, else the exact
    state's residual.

    Parameters
    ----------
    settings : FaultDetectionSettings
    robot : Robot
        The nominal robot.
    model : LinearModel
        Its linear model.
    told : ValveSettings
        The valves as the controllers are told.
    estimator : Estimator
        The controller side's estimator (``gives_innovations`` chooses the monitor).
    belief : ActuatorBelief
        The controller side's actuator belief.
    process_noise : ndarray, shape (n,)
        The estimator's process noise, N/sqrt(Hz) (the exact-state residual's covariance).
    Ts : float
        Controller period, s.
    h : float
        RK4 step of the exact-state one-step prediction, s.

    Returns
    -------
    FaultMonitor
    """
    if estimator.gives_innovations:
        return InnovationMonitor(settings, robot, estimator, belief)
    return ResidualMonitor(settings, robot, model, told, belief, process_noise, Ts, h)
