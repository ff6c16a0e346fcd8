"""The disturbance set's cost per step stays bounded however many gusts and loads a flight has had,
with the same bits as summing the models one by one (docs/plant.md, "Cost per step")."""

from __future__ import annotations

import math
import struct
import tracemalloc

import numpy as np
import pytest

from sitl.plant.disturbances import Affine, DisturbanceSet, Gust, HangingLoad, gust_floor_s

DT_S = 0.001


def _bits(aff: Affine) -> bytes:
    return struct.pack("<6d", *aff[0], *aff[1])


def _reference(models: list, t_s: float) -> Affine:
    """The plain sum: every model's affine_Nm in the order added (what the set did before planning)."""
    mx = my = mz = cx = cy = cz = 0.0
    for m in models:
        (ax, ay, az), (tx, ty, tz) = m.affine_Nm(t_s)
        mx += ax
        my += ay
        mz += az
        cx += tx
        cy += ty
        cz += tz
    return (mx, my, mz), (cx, cy, cz)


def _events(seed: int, n: int, period_s: float) -> list[tuple[float, str, list[float], int]]:
    rs = np.random.default_rng(seed)
    return [(0.05 + k * period_s, "load" if k % 2 else "gust", rs.uniform(-1.0, 1.0, 4).tolist(),
             int(rs.integers(0, 4))) for k in range(n)]


def _make(kind: str, u: list[float], d: int, t_s: float, shared: np.random.Generator) -> HangingLoad | Gust:
    duration = 1.5 if d == 2 else 0.0
    if kind == "load":
        return HangingLoad(0.1 + 0.05 * u[0], 0.1 * u[1], 0.1 * u[2], t_s, duration, (0.01 * u[3], 0.0, 0.002))
    turbulence = 0.0 if d == 1 else 0.3 * (1.0 + u[3])  # up to 0.6: some steps with 1 + 0.6 n near 0
    return Gust(2.0 + u[0], 1.5 + u[1], 0.01 + 0.01 * abs(u[2]), t_s, shared if turbulence else None,
                turbulence=turbulence, duration_s=duration)


@pytest.mark.parametrize("bank_min", [1, 4, 10**9])
def test_same_bits_as_the_model_by_model_sum(bank_min: int) -> None:
    # The vehicle's way: gusts share one generator, so the order of their noise draws matters too.
    events = _events(5, 60, 0.12)
    sets = DisturbanceSet(bank_min=bank_min)
    ref: list = []
    rng_set = np.random.default_rng(9)
    rng_ref = np.random.default_rng(9)
    pending = list(events)
    banked = False
    times = [k * DT_S for k in range(9000)]
    times[6000:6000] = [5.0 - k * DT_S for k in range(1500)]  # time goes back (a reset) and on again
    for k, t_s in enumerate(times):
        while pending and pending[0][0] <= t_s:
            _, kind, u, d = pending.pop(0)
            sets.add(_make(kind, u, d, t_s, rng_set))
            ref.append(_make(kind, u, d, t_s, rng_ref))
        if k == 8000:  # a clear, then more events
            sets.clear()
            ref.clear()
            pending = [(t_s + e[0] * 0.1, *e[1:]) for e in _events(6, 12, 0.1)]
        ref[:] = [m for m in ref if not m.expired(t_s)]  # the set drops expired models for good
        got = sets.affine_Nm(t_s)
        assert _bits(got) == _bits(_reference(ref, t_s)), f"step {k} at t = {t_s} s"
        banked = banked or sets.planned_floor_gusts() > 0
    assert banked == (bank_min < 10**9)


def test_set_torque_is_the_affine_torque() -> None:
    s = DisturbanceSet(rng=np.random.default_rng(1), bank_min=1)
    for k in range(5):
        s.add_load(0.1, 0.05 * k, -0.02, 0.0)
        s.add_gust(1.0 + k, 2.0, 0.01, 0.0)
    q = (math.cos(0.2), math.sin(0.2), 0.0, 0.0)
    for k in range(1000):
        s.affine_Nm(k * DT_S)
    assert s.planned_floor_gusts() == 5
    ref = DisturbanceSet(rng=np.random.default_rng(1), bank_min=10**9)
    for k in range(5):
        ref.add_load(0.1, 0.05 * k, -0.02, 0.0)
        ref.add_gust(1.0 + k, 2.0, 0.01, 0.0)
    for k in range(1000):
        ref.affine_Nm(k * DT_S)
    assert s.torque_Nm(1.0, q) == ref.torque_Nm(1.0, q)


def _long_flight(n: int, period_s: float = 0.1, decay_s: float = 0.01) -> tuple[DisturbanceSet, float, list[int]]:
    """n loads and n turbulent gusts (until cleared), one of each every period_s; calls per step after."""
    rng = np.random.default_rng(3)
    s = DisturbanceSet()
    calls: list[int] = []
    t_s = 0.0
    k = 0
    for i in range(n):
        start = i * period_s
        s.add(HangingLoad(0.05, 0.1, -0.05, start))
        s.add(Gust(2.0, 1.6, decay_s, start, rng))
        while t_s < start + period_s:
            s.affine_Nm(t_s)
            calls.append(s.calls_last_step)
            k += 1
            t_s = k * DT_S
    return s, t_s, calls


def test_models_evaluated_per_step_stay_bounded() -> None:
    n = 200
    s, t_s, calls = _long_flight(n)
    assert len(s) == 2 * n  # nothing expires: every load and gust acts until cleared
    # Once BANK_MIN gusts are at their floor they are evaluated together: one by one only the
    # gusts still decaying (a gust reaches its floor ~0.44 s after it fires: at most 5 at once).
    floor_after_s = gust_floor_s(Gust(1.0, 1.0, 0.01, 0.0, None, turbulence=0.0))
    assert floor_after_s < 0.5
    banked_from = int((DisturbanceSet.BANK_MIN * 0.1 + 0.5) / DT_S)
    assert max(calls[banked_from:]) <= 6
    assert max(calls) <= DisturbanceSet.BANK_MIN + 6
    for k in range(1000):  # the last gusts reach their floor
        s.affine_Nm(t_s + k * DT_S)
    t_s += 1000 * DT_S
    plan = s._plan
    for k in range(3000):  # all at the floor: nobody evaluated one by one, and no re-planning
        s.affine_Nm(t_s + k * DT_S)
        assert s.calls_last_step == 0
    assert s._plan is plan and s.planned_floor_gusts() == n


def test_memory_stays_bounded_after_many_events() -> None:
    n = 50  # kept: 50 gusts x 3 new 1024-draw blocks would be ~1.2 MB, far above the bound below
    s, t_s, _ = _long_flight(n)
    tracemalloc.start()
    try:
        for k in range(1100):  # every gust draws a new noise block, now traced (it replaces an untraced one)
            s.affine_Nm(t_s + k * DT_S)
        t_s += 1100 * DT_S
        before = tracemalloc.take_snapshot()
        for k in range(3000):  # 3 s more: every gust draws ~3 new noise blocks, which replace the old
            s.affine_Nm(t_s + k * DT_S)
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    grown = sum(d.size_diff for d in after.compare_to(before, "filename"))
    assert grown < 256 * 1024, f"grew {grown} bytes over 3 s of steps"
    assert len(s) == 2 * n
    assert all(len(g._block) == 1024 for g in s.models if isinstance(g, Gust))


def test_finished_models_leave_nothing_behind() -> None:
    rng = np.random.default_rng(4)
    s = DisturbanceSet(bank_min=1)
    t_s = 0.0
    k = 0
    peak = 0
    added = 0
    while t_s < 12.0:
        if added < 200 and t_s >= added * 0.05:  # one load and one gust every 50 ms, each for 1 s
            s.add(HangingLoad(0.1, 0.1, 0.0, t_s, 1.0))
            s.add(Gust(1.0, 1.0, 0.01, t_s, rng, duration_s=1.0))
            added += 1
        s.affine_Nm(t_s)
        peak = max(peak, len(s))
        k += 1
        t_s = k * DT_S
    assert added == 200
    assert peak <= 2 * 21  # a window of 1 s holds at most 21 of each
    assert len(s) == 0 and s.affine_Nm(t_s) == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert s.planned_floor_gusts() == 0


def test_a_gust_first_asked_at_its_floor_joins_the_others() -> None:
    # Gusts whose start lies far back (nothing asked them while they decayed): they draw their
    # first block at the floor, are asked one by one for that step, then evaluated together.
    rng_a = np.random.default_rng(8)
    rng_b = np.random.default_rng(8)
    s = DisturbanceSet(bank_min=2)
    ref: list = []
    for i in range(3):
        s.add(Gust(1.0 + i, 2.0, 0.01, 0.1 * i, rng_a))
        ref.append(Gust(1.0 + i, 2.0, 0.01, 0.1 * i, rng_b))
    for k in range(50):
        t_s = 10.0 + k * DT_S
        assert _bits(s.affine_Nm(t_s)) == _bits(_reference(ref, t_s))
    assert s.planned_floor_gusts() == 3 and s.calls_last_step == 0
