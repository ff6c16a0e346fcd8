"""Tick records compared field by field (the compiled tick's and the runs' tests): no tests here."""

from __future__ import annotations

from sitl.vehicle.records import TickRecord


def fields(r: TickRecord) -> tuple:
    """Every field of a record, in order, as one comparable tuple (the events included)."""
    return (r.t_ns, r.ctrl, r.eta, r.sigma, r.eta_ref, r.control, r.truth_eta, r.truth_sigma, r.omega_rad_s,
            r.dist_torque_Nm, r.saturated, r.events)
