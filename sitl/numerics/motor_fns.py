"""The rotors' arithmetic (docs/architecture.md, "The plant"),
marked by jit (CPython in the classes, compiled in the batch kernel): the first-order speed
lag and the rotor torque. Called by sitl.plant.motors.Motors and by the batch kernel.
"""

from __future__ import annotations

from sitl.numerics.jit import jit

Rotor4 = tuple[float, float, float, float]


@jit
def lag(w: float, cmd: float, lo: float, hi: float, eff_root: float, alpha_up: float, alpha_down: float) -> float:
    """One rotor's speed after one step: the command clipped to [lo, hi], times sqrt(eff), then
    w += (c - w) alpha, alpha_up when speeding up and alpha_down when slowing down
    (alpha = 1 - exp(-dt/tau), exact for a constant command)."""
    c = lo if cmd < lo else hi if cmd > hi else cmd
    c = c * eff_root
    return w + (c - w) * (alpha_up if c > w else alpha_down)


@jit
def lag4(w1: float, w2: float, w3: float, w4: float, c1: float, c2: float, c3: float, c4: float,
         lo: float, hi: float, e1: float, e2: float, e3: float, e4: float,
         alpha_up: float, alpha_down: float) -> Rotor4:
    """The four rotors' speeds after one step of the lag (see lag)."""
    return (lag(w1, c1, lo, hi, e1, alpha_up, alpha_down), lag(w2, c2, lo, hi, e2, alpha_up, alpha_down),
            lag(w3, c3, lo, hi, e3, alpha_up, alpha_down), lag(w4, c4, lo, hi, e4, alpha_up, alpha_down))


@jit
def rotor_torque(w1: float, w2: float, w3: float, w4: float, lkf: float, k_t: float,
                 f1: float, f2: float, f3: float, f4: float, d1: float, d2: float, d3: float, d4: float
                 ) -> tuple[float, float, float]:
    """Body torque (N m) of the '+' frame's rotors at speeds w (rad/s): lkf = l k_F, thrust
    factors f_i and drag factors d_i (1 for the plain rotor model).

    tau_x = l k_F (f4 w4^2 - f2 w2^2), tau_y = l k_F (f1 w1^2 - f3 w3^2),
    tau_z = k_T (d1 w1^2 + d3 w3^2 - d2 w2^2 - d4 w4^2).
    """
    s1 = w1 * w1
    s2 = w2 * w2
    s3 = w3 * w3
    s4 = w4 * w4
    return (lkf * (f4 * s4 - f2 * s2), lkf * (f1 * s1 - f3 * s3), k_t * (d1 * s1 + d3 * s3 - d2 * s2 - d4 * s4))
