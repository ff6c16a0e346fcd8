"""Endurance: what a long flight keeps stays bounded (docs/architecture.md, "Endurance")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.runners.loopstats import HIST_BUCKETS, LoopStats, bucket_floor_ns, bucket_index
from sitl.vehicle.tick import Vehicle


def _feed(st: LoopStats, rng: np.random.Generator, windows: int, per_window: int) -> list[int]:
    costs: list[int] = []
    k = 0
    for _ in range(windows):
        for _ in range(per_window):
            deadline = k * 1_000_000
            # lateness and cost with a heavy tail up to 150 ms (past the histograms' range)
            late = int(rng.exponential(20_000)) if rng.random() > 0.01 else int(rng.uniform(0, 150e6))
            cost = 40_000 + int(rng.exponential(15_000)) + (int(rng.uniform(0, 150e6)) if rng.random() < 0.002 else 0)
            st.record(deadline, deadline + late, deadline + late + cost)
            costs.append(cost)
            k += 1
        st.take_window(k * 1_000_000)
    return costs


def test_loop_histograms_are_small_and_never_reallocated() -> None:
    st = LoopStats(1_000_000, window_ticks=500, wall_ns=lambda: 0, cpu_ns=lambda: 0, thread_cpu_ns=lambda: 0)
    hists = (st._h_err, st._h_late, st._h_cost)
    ids = [id(h) for h in hists]
    assert all(h.nbytes <= 300_000 for h in hists)  # written whole at start: no pages committed later
    costs = _feed(st, np.random.default_rng(3), windows=40, per_window=500)
    assert [id(h) for h in (st._h_err, st._h_late, st._h_cost)] == ids
    assert all(h.size == HIST_BUCKETS for h in hists)
    assert int(st._h_cost.sum()) == len(costs) == st.ticks
    s = st.summary()
    ordered = sorted(costs)
    for q, got_us in ((50, s.tick_cost_p50_us), (99, s.tick_cost_p99_us)):
        exact_ns = ordered[math.ceil(q / 100 * len(ordered)) - 1]  # the rank the histogram uses
        # 100 ns buckets below 2 ms: the bucket's floor, within one bucket of the exact value
        assert 0 <= exact_ns / 1000.0 - got_us < 0.1
    assert s.tick_cost_max_us == pytest.approx(max(costs) / 1000.0)


def test_bucket_edges_are_monotonic_and_consistent() -> None:
    values = np.array([0, 99, 100, 1_999_999, 2_000_000, 2_009_999, 2_010_000, 99_999_999, 100_000_000, 10**12])
    idx = bucket_index(values)
    assert list(idx) == sorted(idx) and int(idx[-1]) == HIST_BUCKETS - 1
    for v, i in zip(values[:-2], idx[:-2]):
        assert bucket_floor_ns(int(i)) <= v < bucket_floor_ns(int(i) + 1)


def test_gusts_and_loads_do_not_pile_up_between_clears() -> None:
    v = Vehicle()
    v.arm()
    for _cycle in range(30):
        v.add_load(0.1, 0.0, 0.1, 0.01)
        v.add_gust(0.6, 0.4, 0.5)
        for _ in range(20):
            v.tick()
        v.clear_disturbances()
        assert len(v.airframe.disturbances) == 0
    v.add_load(0.1, 0.0, 0.1, 0.005)  # a load with a duration is dropped when it ends
    for _ in range(10):
        v.tick()
    assert len(v.airframe.disturbances) == 0


def test_link_view_streaming_figures_keep_the_last_window_in_fixed_memory() -> None:
    from gcs.link import LinkViewTracker

    tr = LinkViewTracker(streaming_maxlen=1000)
    held = (tr._rates.nbytes, tr._ages.nbytes)
    for i in range(2500):  # 66 ms apart: 1 s of streaming, then 2.5 windows' worth of SPRX
        rate = 200.0 if i < 1500 else 190.0 + (i % 7)
        tr.on_setpoint_rx(i * 66_000, rate, 3.0 + (i % 5 == 0) * 10.0 * (i < 1500), 0)
    view = tr.view([])
    assert (tr._rates.nbytes, tr._ages.nbytes) == held
    assert view.streaming_samples == 1000
    last = [190.0 + (i % 7) for i in range(1500, 2500)]  # only the last 1000 count
    assert view.streaming_sp_rate_hz == float(np.median(last))
    assert view.streaming_sp_rate_min_hz == 190.0
    assert view.streaming_sp_age_max_ms == 3.0  # the 13 ms ages before i = 1500 have left the window


def test_writer_keeps_chunk_indexes_as_bytes_with_the_same_summary(tmp_path) -> None:
    from mcap.reader import make_reader

    from logio.writer import McapWriter

    path = tmp_path / "t.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f, library="test")
        cids = [w.raw_channel(f"/t{k}", "raw") for k in range(5)]
        for s in range(30):
            for k, cid in enumerate(cids):
                w.add(cid, s * 1_000_000_000 + k, s, b"x" * (k + 1))
        w.finish()
    assert w.chunk_count == 30 and not isinstance(w._chunk_indexes, list)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        chunks = summary.chunk_indexes
        assert [c.message_start_time for c in chunks] == [s * 1_000_000_000 for s in range(30)]
        assert all(len(c.message_index_offsets) == 5 for c in chunks)
        assert sum(1 for _ in make_reader(f).iter_messages()) == 150
