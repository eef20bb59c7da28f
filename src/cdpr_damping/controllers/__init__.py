"""Controllers: one interface (:class:`Controller`), the two-stage controllers and the MPC."""

from .base import Controller, OpenLoop, ValveCommand

__all__ = ["Controller", "OpenLoop", "ValveCommand"]
