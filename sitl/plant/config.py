"""The airframe's constants, read from the parameter table (docs/architecture.md, "The plant").

Every constant that is a parameter takes its default from `protocol.params`; the
few that are not parameters (the Coulomb smoothing speed) are defined here. SI units.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from protocol.mapping import max_total_thrust_n as _max_total_thrust_n
from protocol.params import ParamError, default, spec
from sitl.numerics.vectors import Vec3

#: Four per-rotor values (1 front, 2 right, 3 back, 4 left).
Rotor4 = tuple[float, float, float, float]

#: Speed at which the smoothed Coulomb friction c * tanh(omega / omega_s) reaches 76 %
#: of c, rad/s. Not a parameter (the design leaves it open): 0.01 rad/s keeps the friction's
#: slope c / omega_s (0.4 N m s on roll) far from RK4's stability limit at 1 ms.
COULOMB_SMOOTHING_RAD_S = 0.01


def _d3(x: str, y: str, z: str) -> Vec3:
    return (default(x), default(y), default(z))


def _d4(a: str, b: str, c: str, d: str) -> Rotor4:
    return (default(a), default(b), default(c), default(d))


@dataclass(frozen=True, slots=True)
class AirframeConfig:
    """Every plant constant. Defaults are the parameter table's SIM_* defaults.

    Units: inertia kg m^2 (nominal, i.e. the controller's), j_scale true/nominal,
    mass kg, arm m, k_f N s^2/rad^2, k_t N m s^2/rad^2, thrust_acc m/s^2, rotor
    limits rad/s, motor_tau s, com_offset m (body FRD, from the pivot), viscous
    N m s, coulomb N m, coulomb_smoothing rad/s, gyro_noise rad/s, att_noise rad,
    gravity and load_gravity m/s^2. The hard plant (docs/plant.md): att_lat_ticks and
    gyro_lat_ticks whole 1 ms ticks, gyro_bias_rad_s rad/s, pend_len_m m (0: loads are
    rigid forces along gravity), pend_damp_per_s 1/s, kf_scale and efficiency per motor
    (unitless, the mixer assumes 1). A rig's imperfections (docs/plant.md): esc_delay_ticks
    whole ticks, esc_steps command levels (0 continuous), motor_slew_rad_s2 rad/s^2 (0 none),
    motor_tau_dn_s s (0: motor_tau_s), gyro_quant_rad_s rad/s (0 none), gyro_lpf_hz Hz
    (0 none), vib_gyro_rad_s rad/s, cf_gain_per_s 1/s (0: the attitude is truth plus noise).
    """

    jxx: float = default("SIM_JXX")
    jyy: float = default("SIM_JYY")
    jzz: float = default("SIM_JZZ")
    j_scale: float = default("SIM_J_SCALE")
    mass_kg: float = default("SIM_MASS")
    arm_length_m: float = default("SIM_ARM_LEN")
    k_f: float = default("SIM_KF")
    k_t: float = default("SIM_KT")
    thrust_acc: float = default("SIM_THRUST_ACC")
    omega_min_rad_s: float = default("SIM_OMEGA_MIN")
    omega_max_rad_s: float = default("SIM_OMEGA_MAX")
    motor_tau_s: float = default("SIM_MOTOR_TAU")
    com_offset_m: Vec3 = _d3("SIM_COM_X", "SIM_COM_Y", "SIM_COM_Z")
    viscous_Nms: Vec3 = _d3("SIM_VISC_XY", "SIM_VISC_XY", "SIM_VISC_Z")
    coulomb_Nm: Vec3 = _d3("SIM_COUL_XY", "SIM_COUL_XY", "SIM_COUL_Z")
    coulomb_smoothing_rad_s: float = COULOMB_SMOOTHING_RAD_S
    gyro_noise_rad_s: float = default("SIM_GYRO_NOISE")
    att_noise_rad: float = default("SIM_ATT_NOISE")
    gravity: float = default("SIM_GRAVITY")
    load_gravity: float = default("SIM_LOAD_G")
    att_lat_ticks: int = int(default("SIM_ATT_LAT"))
    gyro_lat_ticks: int = int(default("SIM_GYRO_LAT"))
    gyro_bias_rad_s: Vec3 = _d3("SIM_GYRO_BIAS_X", "SIM_GYRO_BIAS_Y", "SIM_GYRO_BIAS_Z")
    pend_len_m: float = default("SIM_PEND_LEN")
    pend_damp_per_s: float = default("SIM_PEND_DAMP")
    kf_scale: Rotor4 = _d4("SIM_KF_M1", "SIM_KF_M2", "SIM_KF_M3", "SIM_KF_M4")
    efficiency: Rotor4 = _d4("SIM_EFF_M1", "SIM_EFF_M2", "SIM_EFF_M3", "SIM_EFF_M4")
    esc_delay_ticks: int = int(default("SIM_ESC_DELAY"))
    esc_steps: int = int(default("SIM_ESC_STEPS"))
    motor_slew_rad_s2: float = default("SIM_MOTOR_SLEW")
    motor_tau_dn_s: float = default("SIM_MOTOR_TAU_DN")
    gyro_quant_rad_s: float = default("SIM_GYRO_QUANT")
    gyro_lpf_hz: float = default("SIM_GYRO_LPF")
    vib_gyro_rad_s: float = default("SIM_VIB_GYRO")
    cf_gain_per_s: float = default("SIM_CF_GAIN")

    def __post_init__(self) -> None:
        if not self.omega_min_rad_s < self.omega_max_rad_s:
            raise ParamError("SIM_OMEGA_MIN must be below SIM_OMEGA_MAX")
        if self.coulomb_smoothing_rad_s <= 0.0:
            raise ParamError("the Coulomb smoothing speed must be positive")
        if self.att_lat_ticks < 0 or self.gyro_lat_ticks < 0:
            raise ParamError("SIM_ATT_LAT and SIM_GYRO_LAT must be whole ticks >= 0")
        if self.pend_len_m < 0.0 or self.pend_damp_per_s < 0.0:
            raise ParamError("SIM_PEND_LEN and SIM_PEND_DAMP must be >= 0")
        if min(self.kf_scale) <= 0.0 or min(self.efficiency) < 0.0:
            raise ParamError("SIM_KF_M* must be > 0 and SIM_EFF_M* >= 0")
        if self.esc_delay_ticks < 0 or self.esc_steps < 0:
            raise ParamError("SIM_ESC_DELAY and SIM_ESC_STEPS must be whole numbers >= 0")
        if min(self.motor_slew_rad_s2, self.motor_tau_dn_s, self.gyro_quant_rad_s, self.vib_gyro_rad_s) < 0.0:
            raise ParamError("SIM_MOTOR_SLEW, SIM_MOTOR_TAU_DN, SIM_GYRO_QUANT and SIM_VIB_GYRO must be >= 0")
        if not 0.0 <= self.gyro_lpf_hz < 500.0:
            raise ParamError("SIM_GYRO_LPF must be 0 (off) or below 500 Hz, half the 1 kHz gyro rate")
        if not 0.0 <= self.cf_gain_per_s < 1000.0:
            raise ParamError("SIM_CF_GAIN must be 0 (off) or below 1000 1/s, the 1 kHz update rate")

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> AirframeConfig:
        """Build from parameter values keyed by SIM_* name (a dict or a ParamStore).

        Names missing from `values` take the table's default; every value is
        validated against the table (ParamError if out of range).
        """

        def get(name: str) -> float:
            try:
                v = values[name]
            except KeyError:
                return default(name)
            return spec(name).validate(v)

        return cls(
            jxx=get("SIM_JXX"),
            jyy=get("SIM_JYY"),
            jzz=get("SIM_JZZ"),
            j_scale=get("SIM_J_SCALE"),
            mass_kg=get("SIM_MASS"),
            arm_length_m=get("SIM_ARM_LEN"),
            k_f=get("SIM_KF"),
            k_t=get("SIM_KT"),
            thrust_acc=get("SIM_THRUST_ACC"),
            omega_min_rad_s=get("SIM_OMEGA_MIN"),
            omega_max_rad_s=get("SIM_OMEGA_MAX"),
            motor_tau_s=get("SIM_MOTOR_TAU"),
            com_offset_m=(get("SIM_COM_X"), get("SIM_COM_Y"), get("SIM_COM_Z")),
            viscous_Nms=(get("SIM_VISC_XY"), get("SIM_VISC_XY"), get("SIM_VISC_Z")),
            coulomb_Nm=(get("SIM_COUL_XY"), get("SIM_COUL_XY"), get("SIM_COUL_Z")),
            gyro_noise_rad_s=get("SIM_GYRO_NOISE"),
            att_noise_rad=get("SIM_ATT_NOISE"),
            gravity=get("SIM_GRAVITY"),
            load_gravity=get("SIM_LOAD_G"),
            att_lat_ticks=int(get("SIM_ATT_LAT")),
            gyro_lat_ticks=int(get("SIM_GYRO_LAT")),
            gyro_bias_rad_s=(get("SIM_GYRO_BIAS_X"), get("SIM_GYRO_BIAS_Y"), get("SIM_GYRO_BIAS_Z")),
            pend_len_m=get("SIM_PEND_LEN"),
            pend_damp_per_s=get("SIM_PEND_DAMP"),
            kf_scale=(get("SIM_KF_M1"), get("SIM_KF_M2"), get("SIM_KF_M3"), get("SIM_KF_M4")),
            efficiency=(get("SIM_EFF_M1"), get("SIM_EFF_M2"), get("SIM_EFF_M3"), get("SIM_EFF_M4")),
            esc_delay_ticks=int(get("SIM_ESC_DELAY")),
            esc_steps=int(get("SIM_ESC_STEPS")),
            motor_slew_rad_s2=get("SIM_MOTOR_SLEW"),
            motor_tau_dn_s=get("SIM_MOTOR_TAU_DN"),
            gyro_quant_rad_s=get("SIM_GYRO_QUANT"),
            gyro_lpf_hz=get("SIM_GYRO_LPF"),
            vib_gyro_rad_s=get("SIM_VIB_GYRO"),
            cf_gain_per_s=get("SIM_CF_GAIN"),
        )

    @property
    def rig_imperfections(self) -> bool:
        """True if any of a rig's imperfections (docs/plant.md) differs from its default."""
        return (self.esc_delay_ticks != 0 or self.esc_steps != 0 or self.motor_slew_rad_s2 != 0.0
                or (self.motor_tau_dn_s != 0.0 and self.motor_tau_dn_s != self.motor_tau_s)
                or self.gyro_quant_rad_s != 0.0 or self.gyro_lpf_hz != 0.0 or self.vib_gyro_rad_s != 0.0
                or self.cf_gain_per_s != 0.0)

    @property
    def nominal_inertia(self) -> Vec3:
        """The controller's inertia (Jxx, Jyy, Jzz), kg m^2."""
        return (self.jxx, self.jyy, self.jzz)

    @property
    def true_inertia(self) -> Vec3:
        """The simulated body's inertia, j_scale x nominal, kg m^2."""
        s = self.j_scale
        return (s * self.jxx, s * self.jyy, s * self.jzz)

    def max_total_thrust_n(self) -> float:
        """Total thrust of the four rotors at omega_max, N."""
        return _max_total_thrust_n(self.k_f, self.omega_max_rad_s)

    def hover_thrust_n(self, acc: float | None = None) -> float:
        """Total thrust mass x acc, N; acc in m/s^2 defaults to thrust_acc (SIM_THRUST_ACC, 11)."""
        return self.mass_kg * (self.thrust_acc if acc is None else acc)
