"""The two sides of the loop as two processes, talking UDP (:mod:`cdpr_damping.wire`).

:func:`serve_controller` runs a :class:`~cdpr_damping.controller_side.ControllerSide`: it
reads ``SAMPLE`` datagrams (sensor frames, optional IMU channels, the tank factor) and answers
each with the ``COMMAND`` of its period. Its **watchdog** closes every valve when no sample
has arrived for ``watchdog`` seconds: it sends a command with every valve closed, flagged
:data:`~cdpr_damping.wire.FLAG_WATCHDOG`, logs it on stderr, and stops.

:func:`serve_plant` runs the simulated robot (:class:`~cdpr_damping.simulate.RobotSide`)
behind the same sockets, so that a lab can rehearse before connecting hardware, in one of two
modes:

- ``lockstep``: the plant waits for the command of each sample before it moves on (resending
  the sample until it comes), so the run is the in-process simulation exactly, whatever the
  machine's load;
- ``realtime``: one sample every ``Ts`` of wall time; a command that has not arrived
  ``compute_delay`` after its tick is a miss and the valves stay closed for that period.

Both loops are bounded (the plant by the run's duration, the controller by ``BYE``, its
watchdog or a sample count) and bind loopback addresses unless told otherwise.
"""

from __future__ import annotations

import ipaddress
import math
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TextIO

from . import _blas
from .controller_side import ControllerSide
from .errors import SettingsError
from .wire import (
    BYE,
    COMMAND,
    FLAG_WATCHDOG,
    SAMPLE,
    Sample,
    WireError,
    closed_command,
    decode,
    encode_bye,
    encode_command,
    encode_sample,
)

__all__ = ["MODES", "ControllerReport", "PlantReport", "parse_address", "serve_controller",
           "serve_plant"]

#: How the plant server paces the run.
MODES = ("lockstep", "realtime")


def parse_address(text: str, name: str, allow_remote: bool = False) -> tuple[str, int]:
    """``HOST:PORT`` as a socket address (an IPv4 literal; loopback unless allowed).

    Parameters
    ----------
    text : str
        E.g. ``"127.0.0.1:9870"``.
    name : str
        The flag, for the error.
    allow_remote : bool
        Accept an address off this machine.

    Returns
    -------
    tuple of (str, int)

    Raises
    ------
    SettingsError
    """
    host, sep, port = str(text).rpartition(":")
    try:
        if not sep:
            raise ValueError("no port")
        addr = ipaddress.IPv4Address(host)
        number = int(port)
        if not 0 <= number <= 65535:
            raise ValueError("port out of range")
    except ValueError as exc:
        raise SettingsError(name, f"must be IPV4:PORT, e.g. 127.0.0.1:9870 ({exc})",
                            text) from None
    if not addr.is_loopback and not allow_remote:
        raise SettingsError(name, "is not a loopback address (pass --allow-remote to talk to "
                            "another machine)", text)
    return str(addr), number


@dataclass
class ControllerReport:
    """What the controller server did.

    Attributes
    ----------
    samples : int
        Samples stepped.
    sent : list of int
        Sequence numbers of the commands sent, in order (resends included).
    stale : int
        Samples older than the last one stepped (ignored).
    resent : int
        Samples received again (their command was sent again, not recomputed).
    bad : int
        Datagrams that were not valid messages.
    watchdog : bool
        Whether the watchdog closed the valves.
    reason : str
        Why the loop ended: ``"bye"``, ``"watchdog"``, ``"no plant"`` or ``"max samples"``.
    """

    samples: int = 0
    sent: list[int] = field(default_factory=list)
    stale: int = 0
    resent: int = 0
    bad: int = 0
    watchdog: bool = False
    reason: str = ""


def _log(stream: TextIO | None, text: str) -> None:
    if stream is not None:
        print(text, file=stream, flush=True)


@_blas.single_threaded_call
def serve_controller(side: ControllerSide, listen: tuple[str, int], plant: tuple[str, int],
                     *, watchdog: float = 0.5, start_timeout: float = 120.0,
                     max_samples: int = 10_000_000, log: TextIO | None = sys.stderr
                     ) -> ControllerReport:
    """Run the controller side behind a UDP socket until the plant says ``BYE`` or goes
    silent.

    Parameters
    ----------
    side : ControllerSide
        Estimator, fault monitor and controller (its ``compute_delay`` sets each command's
        period start).
    listen : tuple of (str, int)
        Address the samples arrive at.
    plant : tuple of (str, int)
        Address the commands go to.
    watchdog : float
        Silence after which every valve is closed and the loop stops, s.
    start_timeout : float
        Longest wait for the first sample, s.
    max_samples : int
        Stop after this many samples.
    log : file, optional
        Where events are logged (default stderr; ``None``: silent).

    Returns
    -------
    ControllerReport
    """
    report = ControllerReport()
    n_a = side.robot.n_a
    Ts = side.Ts
    last_seq = -1
    last_data = b""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(listen)
        _log(log, f"controller side listening on {listen[0]}:{listen[1]}, commands to "
                  f"{plant[0]}:{plant[1]}, watchdog {watchdog:g} s")
        silent_since = time.monotonic()
        while report.samples < max_samples:
            limit = start_timeout if last_seq < 0 else watchdog
            left = silent_since + limit - time.monotonic()
            if left <= 0:
                if last_seq < 0:
                    report.reason = "no plant"
                    _log(log, f"no sample within {start_timeout:g} s: stopping")
                    return report
                sock.sendto(encode_command(last_seq + 1, math.nan, Ts, closed_command(n_a),
                                           FLAG_WATCHDOG), plant)
                report.sent.append(last_seq + 1)
                report.watchdog, report.reason = True, "watchdog"
                _log(log, f"watchdog: no sample for {watchdog:g} s after sample {last_seq}: "
                          f"every valve closed")
                return report
            sock.settimeout(left)
            try:
                data = sock.recv(65536)
            except (TimeoutError, ConnectionRefusedError):
                continue
            try:
                kind, _, seq, t, body = decode(data)
            except WireError as exc:
                report.bad += 1
                _log(log, f"ignored a datagram: {exc}")
                continue
            if kind == BYE:
                report.reason = "bye"
                _log(log, f"plant said bye after {seq} samples")
                return report
            if kind != SAMPLE:
                report.bad += 1
                continue
            silent_since = time.monotonic()
            if seq == last_seq:
                report.resent += 1
                sock.sendto(last_data, plant)
                report.sent.append(seq)
                continue
            if seq < last_seq:
                report.stale += 1
                continue
            if last_seq < 0:
                _log(log, f"first sample (seq {seq}, t = {t:g} s)")
            sample: Sample = body  # type: ignore[assignment]
            command = side.step(t, sample.frames, sample.state, sample.tank_factor)
            last_data = encode_command(seq, t + side.compute_delay, Ts, command)
            sock.sendto(last_data, plant)
            report.sent.append(seq)
            report.samples += 1
            last_seq = seq
    report.reason = "max samples"
    return report


@dataclass
class PlantReport:
    """What the plant server did.

    Attributes
    ----------
    applied : list of int
        Sequence numbers of the commands applied, in order.
    missed : list of int
        Samples whose command did not come in time (valves closed for their period).
    late : int
        Commands that came after their period had started (dropped).
    resends : int
        Samples sent again while waiting (lockstep mode).
    reason : str
        ``"done"`` or ``"controller silent"``.
    """

    applied: list[int] = field(default_factory=list)
    missed: list[int] = field(default_factory=list)
    late: int = 0
    resends: int = 0
    reason: str = ""


@_blas.single_threaded_call
def serve_plant(rig: Any, n_steps: int, Ts: float, compute_delay: float,
                listen: tuple[str, int], controller: tuple[str, int], *,
                send_state: bool = False, mode: str = "lockstep", resend: float = 0.05,
                timeout: float = 2.0, start_timeout: float = 120.0,
                clock: Callable[[], float] = time.monotonic,
                log: TextIO | None = sys.stderr) -> PlantReport:
    """Run the simulated robot behind a UDP socket for ``n_steps`` samples.

    Parameters
    ----------
    rig : RobotSide
        The robot side, reset.
    n_steps : int
        Samples of the run.
    Ts : float
        Period, s.
    compute_delay : float
        Time from a sample to its command taking effect, s.
    listen : tuple of (str, int)
        Address the commands arrive at.
    controller : tuple of (str, int)
        Address the samples go to.
    send_state : bool
        Send the exact state with every sample (the controller side's exact estimator).
    mode : {"lockstep", "realtime"}
        How the run is paced (see the module's description).
    resend : float
        Lockstep: interval at which an unanswered sample is sent again, s.
    timeout : float
        Lockstep: silence of the controller after which the plant closes its valves and
        stops, s.
    start_timeout : float
        Lockstep: longest wait for the first command, s.
    clock : callable
        Wall clock, s.
    log : file, optional
        Where events are logged.

    Returns
    -------
    PlantReport
    """
    if mode not in MODES:
        raise SettingsError("mode", f"must be one of {', '.join(MODES)}", mode)
    report = PlantReport()
    n_a = rig.sim.robot.n_a
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(listen)
        _log(log, f"plant listening on {listen[0]}:{listen[1]}, samples to "
                  f"{controller[0]}:{controller[1]} ({mode}, {n_steps} samples)")
        start = clock()
        for k in range(n_steps):
            t = rig.t
            sample = Sample(k, t, rig.frames(t), rig.tank_factor(),
                            rig.sim.absolute_state if send_state else None)
            data = encode_sample(sample)
            if mode == "realtime":
                due = start + k * Ts
                wait = due - clock()
                if wait > 0:
                    time.sleep(wait)
                sock.sendto(data, controller)
                command = _await(sock, k, n_a, due + compute_delay, None, data, controller,
                                 clock, report)
            else:
                limit = start_timeout if k == 0 else timeout
                sock.sendto(data, controller)
                command = _await(sock, k, n_a, clock() + limit, resend, data, controller, clock,
                                 report)
                if command is None:
                    report.reason = "controller silent"
                    _log(log, f"no command for sample {k} within {limit:g} s: valves closed, "
                              f"stopping")
                    rig.command(closed_command(n_a), Ts, t + compute_delay)
                    rig.advance(t + Ts)
                    return report
            if command is None:
                report.missed.append(k)
                command = closed_command(n_a)
            else:
                report.applied.append(k)
            rig.command(command, Ts, t + compute_delay)
            rig.advance(t + Ts)
        for _ in range(3):
            sock.sendto(encode_bye(n_steps, rig.t), controller)
    report.reason = "done"
    return report


def _await(sock: socket.socket, k: int, n_a: int, until: float, resend: float | None,
           data: bytes, controller: tuple[str, int], clock: Callable[[], float],
           report: PlantReport):
    """The command of sample ``k``, or None when ``until`` passes first."""
    next_resend = None if resend is None else clock() + resend
    while True:
        now = clock()
        if now >= until:
            return None
        wake = until if next_resend is None else min(until, next_resend)
        sock.settimeout(max(wake - now, 1e-4))
        try:
            payload = sock.recv(65536)
        except (TimeoutError, ConnectionRefusedError):
            if next_resend is not None and clock() >= next_resend:
                sock.sendto(data, controller)
                report.resends += 1
                next_resend = clock() + resend  # type: ignore[operator]
            continue
        try:
            kind, flags, seq, _, body = decode(payload)
        except WireError:
            continue
        if kind != COMMAND:
            continue
        if seq != k or flags & FLAG_WATCHDOG:
            if seq < k:
                report.late += 1
            continue
        _, command = body  # type: ignore[misc]
        if len(command.open_at) != n_a:
            continue
        return command
