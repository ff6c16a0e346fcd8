"""The numerics (sitl/numerics, docs/batch.md "The numerics once"): each function's compiled form
(the batch kernel's) gives, float for float, what CPython computes from the same source (the
classes' path), and the classes built on them keep their behaviour."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from protocol.params import ParamStore
from sitl.numerics import law_fns, mixer_fns, motor_fns, observer_fns, rigid_fns, td_fns
from sitl.numerics.jit import compiled
from sitl.plant.airframe import Airframe
from sitl.plant.config import AirframeConfig
from sitl.plant.rigid_body import RigidBody

RNG = np.random.default_rng(20)


def _floats(n: int, scale: float = 1.0) -> list[float]:
    """n floats of mixed magnitudes and signs, with exact zeros among them."""
    x = RNG.standard_normal(n) * scale * 10.0 ** RNG.integers(-4, 3, n)
    x[RNG.random(n) < 0.1] = 0.0
    return [float(v) for v in x]


def _same(a: object, b: object) -> bool:
    """Equal to the bit (nan equal to nan, -0.0 not equal to 0.0), tuples element by element."""
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, bool) or isinstance(b, bool):
        return bool(a) == bool(b)
    fa, fb = float(a), float(b)  # type: ignore[arg-type]
    return (math.isnan(fa) and math.isnan(fb)) or (fa == fb and math.copysign(1.0, fa) == math.copysign(1.0, fb))


#: The observer's exponents, 1/(1-d) and (1+d)/(1-d) for d in [-1, 0], are in [0, 1].
EXPONENTS = {"theta": (1,), "smo_axis": (7, 8), "rdcdrc_law": (32, 33), "cdrc_law": (26, 27)}

# (function, how many float arguments, which of them must be > 0, which are bools)
CASES: list[tuple[Callable[..., object], int, tuple[int, ...], tuple[int, ...]]] = [
    (td_fns.fhan, 4, (2, 3), ()),
    (td_fns.wrap_pi, 1, (), ()),
    (td_fns.td_step, 12, (9, 10, 11), ()),
    (td_fns.td_advance, 9, (6, 7, 8), ()),
    (observer_fns.theta, 2, (1,), ()),
    (observer_fns.smo_axis, 9, (4, 5, 6, 7, 8), ()),
    (observer_fns.drc_step, 7, (6,), ()),
    (law_fns.outer_loop, 10, (9,), ()),
    (law_fns.rdcdrc_inner_axis, 11, (5, 6, 7, 8, 9), ()),
    (law_fns.rdcdrc_law, 36, tuple(range(24, 35)), ()),
    (law_fns.cdrc_law, 28, tuple(range(21, 28)), ()),
    (law_fns.pid_law, 36, tuple(range(22, 36)), (18, 19, 20, 21)),
    (mixer_fns.mix, 9, (3, 4, 5, 6, 7, 8), ()),
    (motor_fns.lag4, 16, tuple(range(8, 16)), ()),
    (motor_fns.rotor_torque, 14, tuple(range(4, 14)), ()),
    (rigid_fns.stage_torque, 20, (6, 7, 8, 9, 10, 11, 12), ()),
    (rigid_fns.derivative, 16, (), ()),
    (rigid_fns.stage, 24, (), ()),
    (rigid_fns.last_stage, 45, (), ()),
]


@pytest.mark.parametrize("fn,n,positive,bools", CASES, ids=[c[0].__name__ for c in CASES])
def test_compiled_equals_cpython_on_random_inputs(fn: Callable[..., object], n: int, positive: tuple[int, ...],
                                                   bools: tuple[int, ...]) -> None:
    py = fn  # the source as CPython runs it (the classes' path)
    fn = compiled(fn)  # the batch kernel's
    for trial in range(300):
        args: list[object] = list(_floats(n, scale=3.0 if trial % 2 else 0.01))
        for i in positive:
            args[i] = abs(float(args[i])) + 1e-3  # type: ignore[arg-type]
        for i in EXPONENTS.get(fn.__name__, ()):
            args[i] = min(1.0, float(args[i]))  # type: ignore[arg-type]
        for i in bools:
            args[i] = bool(RNG.random() < 0.5)
        got, want = fn(*args), py(*args)
        assert _same(got, want), (fn.__name__, args, got, want)


def test_the_rig_step_is_the_generic_step_with_the_airframes_torque() -> None:
    """RigidBody.step_rig (one compiled call) gives step()'s floats under Airframe's stage torque."""
    cfg = AirframeConfig.from_params(ParamStore().as_dict())
    af = Airframe(cfg, np.random.default_rng(1))
    coef = af._coef  # the airframe's per-step coefficients, read by its torque function
    coef[:] = [0.01, -0.02, 0.003, 0.004, -0.001, 0.0002]
    a, b = RigidBody(cfg.true_inertia), RigidBody(cfg.true_inertia)
    for body in (a, b):
        body.reset((0.95, 0.1, -0.2, 0.15), (0.4, -0.3, 0.2))
    for _ in range(500):
        a.step(0.001, af._torque_fn)
        b.step_rig(0.001, coef, cfg.viscous_Nms, cfg.coulomb_Nm, cfg.coulomb_smoothing_rad_s)
        assert a.q == b.q and a.omega == b.omega
    assert abs(a.omega[0] - 0.4) > 1e-3  # the body did turn under the torques


def test_the_lag_takes_separate_up_and_down_constants() -> None:
    up, down = 0.5, 0.1
    assert motor_fns.lag(100.0, 200.0, 50.0, 800.0, 1.0, up, down) == 150.0
    assert motor_fns.lag(200.0, 100.0, 50.0, 800.0, 1.0, up, down) == pytest.approx(190.0)
    assert motor_fns.lag(200.0, 1000.0, 50.0, 800.0, 1.0, up, up) == 500.0  # clipped to 800 first


def test_the_kernel_has_no_arithmetic_of_its_own_for_the_laws_and_plant() -> None:
    """The batch kernel composes sitl.numerics: none of the laws' or plant's expressions is
    written in it again (the check issue 20 asks of `duplicates`, as a test)."""
    import inspect

    from sitl.numerics import chunk_fns
    from sitl.studies.batch import kernel

    src = inspect.getsource(kernel) + inspect.getsource(chunk_fns)
    for fragment in ("fhan(", "math.tanh", "copysign", "math.sqrt", "inv_delta)", "0.5 * (x"):
        assert fragment not in src.replace("import", ""), fragment


def test_the_cache_is_keyed_on_every_numerics_source(tmp_path) -> None:
    """numba checks only a function's own file; the batch kernel calls law_fns and the rest, so
    every cache entry also carries the digest of sitl/numerics' sources: an edit of any of them
    recompiles the kernel instead of loading machine code of the old law."""
    from sitl.numerics import jit as jit_module
    from sitl.studies.batch import kernel

    dispatcher: Any = compiled(kernel.step_chunk)
    cache = dispatcher._cache
    sig = dispatcher.signatures[0] if dispatcher.signatures else None
    codegen = dispatcher.targetctx.codegen()
    key = cache._index_key(sig, codegen)
    assert key[-1] == jit_module.numerics_digest()
    before = jit_module.numerics_digest()
    jit_module.numerics_digest.cache_clear()
    try:
        jit_module._PACKAGE, saved = tmp_path, jit_module._PACKAGE  # a changed package: another digest
        for src in sorted(saved.glob("*.py")):
            (tmp_path / src.name).write_bytes(src.read_bytes())
        (tmp_path / "law_fns.py").write_bytes((saved / "law_fns.py").read_bytes() + b"\n# changed\n")
        assert jit_module.numerics_digest() != before
        assert cache._index_key(sig, codegen)[-1] != key[-1]
    finally:
        jit_module._PACKAGE = saved
        jit_module.numerics_digest.cache_clear()
    assert jit_module.numerics_digest() == before


def test_the_classes_path_neither_imports_numba_nor_compiles() -> None:
    """A process that flies one vehicle runs the numerics as CPython: importing the laws and the
    plant and flying a tick leaves numba unimported (a lazy compile inside a 1 kHz loop would
    stall it)."""
    import subprocess
    import sys

    code = ("import sys\n"
            "from protocol.params import ParamStore\n"
            "from sitl.vehicle.tick import Vehicle\n"
            "for ctrl in (0, 1, 2):\n"
            "    p = ParamStore(); p.set('CTRL_TYPE', ctrl); v = Vehicle(p); v.arm()\n"
            "    for _ in range(50): v.tick()\n"
            "print('numba' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "False", out.stderr
    assert compiled(law_fns.rdcdrc_law) is compiled(law_fns.rdcdrc_law)  # built once, then kept
    with pytest.raises(TypeError, match="not marked"):
        compiled(math.hypot)  # type: ignore[arg-type]


def test_the_switching_terms_switch_off_one_at_a_time() -> None:
    """RD_KA scales the variable gain a = ka |fv_hat| and RD_K3 = 0 drops k3 sign(e): eq. 28 by hand
    (xi 0.5, sigma 0.2, eta_r2 0.1, sigma_r 0.05, fv 2.0, k1 3, k2 2.5, k3 2, delta 0.3)."""
    es = 0.2 - 0.05  # e_sigma, inside the boundary layer: sat = es / delta
    linear = 0.5 - 3.0 * (0.2 - 0.1) - 2.5 * es
    args = (0.5, 0.2, 0.1, 0.05, 2.0, 3.0, 2.5)
    full = law_fns.rdcdrc_inner_axis(*args, 2.0, 0.3, 1.0 / 0.3, 1.0)
    assert full == pytest.approx(linear - 2.0 - 2.0 * es / 0.3, rel=1e-15)
    assert law_fns.rdcdrc_inner_axis(*args, 2.0, 0.3, 1.0 / 0.3, 0.0) == pytest.approx(linear - 2.0, rel=1e-15)
    assert law_fns.rdcdrc_inner_axis(*args, 0.0, 0.3, 1.0 / 0.3, 1.0) == pytest.approx(linear - 2.0 * es / 0.3,
                                                                                      rel=1e-15)
    values = ParamStore()
    values.set("RD_K3", 0.0)  # accepted: the law without its constant switching term
    values.set("RD_KA", 0.0)
    from sitl.control.rdcdrc import RdcdrcGains

    gains = RdcdrcGains.from_params(values.as_dict())
    assert (gains.k3, gains.ka) == (0.0, 0.0)
