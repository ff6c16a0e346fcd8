"""The three built-in attitude laws' specs: PID, CDRC and RDCDRC (docs/controllers.md).

Each is declared in pyproject.toml's ``rdcdrc.controllers`` entry points like any
plug-in. This module imports no flight code: the laws' classes are named by their
import paths and resolved on the vehicle side (sitl.control.factory).
"""

from __future__ import annotations

from protocol.controllers import ControllerSpec
from protocol.params import ParamSpec, param


def _pid_params() -> tuple[ParamSpec, ...]:
    """PX4 names and structure; the values of the paper and tuned presets (docs/controllers.md)."""
    rows: list[ParamSpec] = []
    for axis, ang_p, rate_p, rate_i, rate_d, t_ang_p, t_rate_p, t_rate_i, t_rate_d in (
        ("ROLL", 6.5, 20.0, 40.0, 0.5, 7.175, 100.5, 384.3, 0.07366),
        ("PITCH", 6.5, 20.0, 40.0, 0.5, 7.175, 100.5, 384.3, 0.07366),
        ("YAW", 4.0, 12.0, 10.0, 0.0, 14.23, 12.05, 103.1, 0.0),
    ):
        a = axis.lower()
        rows += [
            param(f"MC_{axis}_P", ang_p, 0.0, 100.0, "1/s", f"PID {a} angle P (angle error to rate setpoint)",
                  "pid", paper=ang_p, tuned=t_ang_p),
            param(f"MC_{axis}RATE_P", rate_p, 0.0, 1000.0, "1/s", f"PID {a} rate P (rad/s^2 per rad/s)",
                  "pid", paper=rate_p, tuned=t_rate_p),
            param(f"MC_{axis}RATE_I", rate_i, 0.0, 5000.0, "1/s^2", f"PID {a} rate I",
                  "pid", paper=rate_i, tuned=t_rate_i),
            param(f"MC_{axis}RATE_D", rate_d, 0.0, 50.0, "", f"PID {a} rate D (on the measurement)",
                  "pid", paper=rate_d, tuned=t_rate_d),
        ]
    rows += [
        param("MC_RATE_INT_LIM", 100.0, 0.0, 1000.0, "rad/s^2",
              "PID rate integrator clamp (each axis); ~0.3 of the pitch authority, as PX4's MC_*R_INT_LIM 0.3", "pid"),
        param("MC_DTERM_CUTOFF", 30.0, 0.0, 500.0, "Hz", "PID derivative low-pass cut-off", "pid",
              min_exclusive=True),
    ]
    return tuple(rows)


PID = ControllerSpec(
    name="pid", ctrl_type=0, title="PID", color="#d62728",
    law="sitl.control.pid:PidController",
    params=_pid_params(),
    description="PX4-style cascade: angle P with the TD's rate feed-forward, then rate PID",
)

CDRC = ControllerSpec(
    name="cdrc", ctrl_type=1, title="CDRC", color="#2ca02c",
    law="sitl.control.cdrc:CdrcController",
    params=(
        param("CDRC_K1", 3.0, 0.0, 100.0, "1/s", "CDRC outer-loop gain k1", "cdrc", min_exclusive=True,
              paper=3.0, tuned=6.417),
        param("CDRC_K2", 2.5, 0.0, 500.0, "1/s", "CDRC linear inner-loop gain k2", "cdrc", min_exclusive=True,
              paper=2.5, tuned=15.3),
        param("CDRC_ZETA", 50.0, 0.0, 1000.0, "rad/s", "CDRC observer bandwidth zeta", "cdrc", min_exclusive=True,
              paper=50.0, tuned=221.0),
        param("CDRC_D", -0.1, -1.0, 0.0, "", "CDRC observer exponent parameter d", "cdrc",
              paper=-0.1, tuned=-0.1),
    ),
    description="composite disturbance rejection: linear inner loop minus the observer's whole-disturbance estimate",
)

RDCDRC = ControllerSpec(
    name="rdcdrc", ctrl_type=2, title="RDCDRC", color="#1f77b4",
    law="sitl.control.rdcdrc:RdcdrcController",
    params=(  # paper eqs. 18-19, 24, 28-32
        param("RD_K1", 3.0, 0.0, 100.0, "1/s", "RDCDRC outer-loop gain k1", "rdcdrc", min_exclusive=True),
        param("RD_K2", 2.5, 0.0, 500.0, "1/s", "RDCDRC inner-loop gain k2", "rdcdrc", min_exclusive=True),
        param("RD_K3", 2.0, 0.0, 100.0, "rad/s^2", "RDCDRC constant switching gain k3 (0: the k3 sign term off)",
              "rdcdrc"),
        param("RD_DELTA", 0.3, 0.0, 10.0, "rad/s", "RDCDRC boundary layer delta of sat()", "rdcdrc",
              min_exclusive=True),
        param("RD_KW", 10.0, 0.0, 1000.0, "rad/s", "RDCDRC DRC gain k_w (low-pass cut-off)", "rdcdrc",
              min_exclusive=True),
        param("RD_ZETA", 50.0, 0.0, 1000.0, "rad/s",
              "RDCDRC observer bandwidth zeta (alpha1 = 2 zeta, alpha2 = zeta^2)", "rdcdrc", min_exclusive=True),
        param("RD_D", -0.1, -1.0, 0.0, "", "RDCDRC observer exponent parameter d", "rdcdrc"),
        param("RD_KA", 1.0, 0.0, 10.0, "",
              "RDCDRC variable-gain scale: a = RD_KA |fv_hat| (1: the paper's law, 0: the term off)", "rdcdrc"),
    ),
    description="robust dual-channel disturbance rejection (the paper's law)",
)

#: Ordered by ctrl_type.
BUILTINS: tuple[ControllerSpec, ...] = (PID, CDRC, RDCDRC)

#: The order of the built-ins' rows in the parameter table (as the table always had them).
BUILTIN_TABLE_ORDER: tuple[ControllerSpec, ...] = (RDCDRC, CDRC, PID)
