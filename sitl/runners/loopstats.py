"""Timing statistics of the 1 kHz loop: period error, lateness, late ticks, tick cost, CPU use.

Per tick the runner calls `record(deadline_ns, start_ns, end_ns)`:

- period error = (start - previous start) - period, signed; its percentiles are of |error|;
- lateness = start - deadline (>= 0 with the deadline scheduler);
- a *late* tick started more than `late_threshold_ns` (0.5 ms) after its deadline, i.e.
  more than 1.5 ms after the previous deadline; `long_periods` counts gaps > 1.5 ms
  between consecutive tick starts (a stall of n ms gives one long period and ~n late ticks);
- tick cost = end - start (the work of the tick, without the wait);
- mean period = least-squares slope of the start times against the tick index.

Every `window_ticks` ticks (1 s) `window_ready` turns True and `take_window()` returns
the /fc/loop record and folds the window into whole-run histograms, from which `summary()`
gives run-long percentiles: 100 ns buckets up to 2 ms, 10 us buckets from 2 ms to 100 ms,
one overflow bucket; the maxima are exact. The histograms are small (30 thousand buckets,
240 kB each) and written whole when made, so the process's memory does not grow as the
run's rare long periods reach new buckets (dense 100 ns buckets to 100 ms were 8 MB each,
their pages committed one by one over a long flight: docs/architecture.md, "Endurance").
"""

from __future__ import annotations

import time
from array import array
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from protocol.quantiles import percentiles

BUCKET_NS = 100  #: fine buckets, 0 .. FINE_LIMIT_NS
FINE_LIMIT_NS = 2_000_000
COARSE_BUCKET_NS = 10_000  #: coarse buckets, FINE_LIMIT_NS .. HIST_LIMIT_NS
HIST_LIMIT_NS = 100_000_000
FINE_BUCKETS = FINE_LIMIT_NS // BUCKET_NS
HIST_BUCKETS = FINE_BUCKETS + (HIST_LIMIT_NS - FINE_LIMIT_NS) // COARSE_BUCKET_NS + 1  # last bucket = overflow
LATE_THRESHOLD_NS = 500_000


def bucket_index(values_ns: np.ndarray) -> np.ndarray:
    """The histogram bucket of each value (ns, >= 0)."""
    coarse = FINE_BUCKETS + (values_ns - FINE_LIMIT_NS) // COARSE_BUCKET_NS
    idx = np.where(values_ns < FINE_LIMIT_NS, values_ns // BUCKET_NS, coarse)
    return np.minimum(idx, HIST_BUCKETS - 1)


def bucket_floor_ns(idx: int) -> int:
    """The lowest value (ns) of bucket idx."""
    if idx < FINE_BUCKETS:
        return idx * BUCKET_NS
    return FINE_LIMIT_NS + (idx - FINE_BUCKETS) * COARSE_BUCKET_NS


def _new_histogram() -> np.ndarray:
    hist = np.empty(HIST_BUCKETS, dtype=np.int64)
    hist.fill(0)  # written now: every page committed at start, none later
    return hist


@dataclass(frozen=True, slots=True)
class LoopSummary:
    """Whole-run loop figures (times in microseconds)."""

    ticks: int
    late_ticks: int
    late_fraction: float
    long_periods: int
    skipped_ticks: int
    mean_period_ms: float
    period_err_p50_us: float
    period_err_p99_us: float
    period_err_p999_us: float
    period_err_max_us: float
    lateness_p50_us: float
    lateness_p99_us: float
    lateness_p999_us: float
    lateness_max_us: float
    tick_cost_p50_us: float
    tick_cost_p99_us: float
    tick_cost_max_us: float
    load: float
    cpu_process_pct: float
    cpu_loop_thread_pct: float
    wall_s: float

    def as_dict(self) -> dict:
        return asdict(self)

    def format(self) -> str:
        return (
            f"{self.ticks} ticks in {self.wall_s:.1f} s, mean period {self.mean_period_ms:.4f} ms; "
            f"period error p50 {self.period_err_p50_us:.1f} us, p99 {self.period_err_p99_us:.1f} us, "
            f"p99.9 {self.period_err_p999_us:.1f} us, max {self.period_err_max_us:.1f} us; "
            f"late (> {LATE_THRESHOLD_NS / 1000:.0f} us after the deadline) {self.late_ticks} "
            f"({100 * self.late_fraction:.3f} %), periods > 1.5 ms {self.long_periods}, "
            f"skipped {self.skipped_ticks}; lateness p99 {self.lateness_p99_us:.1f} us; "
            f"tick cost p50 {self.tick_cost_p50_us:.1f} us, p99 {self.tick_cost_p99_us:.1f} us, "
            f"max {self.tick_cost_max_us:.1f} us; loop load {100 * self.load:.1f} %, "
            f"CPU process {self.cpu_process_pct:.1f} %, loop thread {self.cpu_loop_thread_pct:.1f} %"
        )


def _hist_percentile_us(hist: np.ndarray, q: float, max_ns: int) -> float:
    total = int(hist.sum())
    if total == 0:
        return 0.0
    rank = max(1, int(np.ceil(q / 100.0 * total)))
    idx = int(np.searchsorted(np.cumsum(hist), rank))
    if idx >= HIST_BUCKETS - 1:
        return max_ns / 1000.0
    return min(bucket_floor_ns(idx), max_ns) / 1000.0


def _window_percentiles_us(values: np.ndarray, qs: tuple[float, ...]) -> list[float]:
    if values.size == 0:
        return [0.0 for _ in qs]
    return [v / 1000.0 for v in percentiles(values, qs, method="higher")]


class LoopStats:
    """Collects per-tick timing; see the module docstring."""

    def __init__(self, period_ns: int, window_ticks: int = 1000, late_threshold_ns: int = LATE_THRESHOLD_NS,
                 wall_ns: Callable[[], int] = time.perf_counter_ns,
                 cpu_ns: Callable[[], int] = time.process_time_ns,
                 thread_cpu_ns: Callable[[], int] = time.thread_time_ns) -> None:
        self.period_ns = int(period_ns)
        self.window_ticks = int(window_ticks)
        self.late_threshold_ns = int(late_threshold_ns)
        self._wall = wall_ns
        self._cpu = cpu_ns
        self._thread_cpu = thread_cpu_ns
        self._w_err = array("q")
        self._w_late = array("q")
        self._w_cost = array("q")
        self._h_err = _new_histogram()
        self._h_late = _new_histogram()
        self._h_cost = _new_histogram()
        self._max = {"err": 0, "late": 0, "cost": 0}
        self._prev_start: int | None = None
        self._first_start: int | None = None
        self.ticks = 0
        self.late_ticks = 0
        self.long_periods = 0
        self.skipped_ticks = 0
        self._cost_sum_ns = 0
        self._sx = self._sy = self._sxx = self._sxy = 0
        self._w_late_ticks = 0
        self._w_cost_sum_ns = 0
        self._t_begin_wall = self._wall()
        self._t_begin_cpu = self._cpu()
        self._t_begin_thread = self._thread_cpu()
        self._w_begin_wall = self._t_begin_wall
        self._w_begin_cpu = self._t_begin_cpu
        self.last_window: dict | None = None

    def record(self, deadline_ns: int, start_ns: int, end_ns: int) -> None:
        """One tick: its deadline, when it started and when its work ended (same clock, ns)."""
        lateness = start_ns - deadline_ns
        prev = self._prev_start
        if self._first_start is not None:
            # least-squares sums of start time against tick index, for the mean period
            k = self.ticks
            y = start_ns - self._first_start
            self._sx += k
            self._sy += y
            self._sxx += k * k
            self._sxy += k * y
        if prev is not None:
            period = start_ns - prev
            self._w_err.append(period - self.period_ns)
            if period > self.period_ns + self.late_threshold_ns:
                self.long_periods += 1
        else:
            self._first_start = start_ns  # tick 0, at y = 0: adds nothing to the sums
        self._prev_start = start_ns
        self._w_late.append(lateness if lateness > 0 else 0)
        cost = end_ns - start_ns
        self._w_cost.append(cost)
        self._w_cost_sum_ns += cost
        if lateness > self.late_threshold_ns:
            self._w_late_ticks += 1
        self.ticks += 1

    @property
    def window_ready(self) -> bool:
        return len(self._w_cost) >= self.window_ticks

    def take_window(self, t_ns: int) -> dict:
        """The /fc/loop record of the window just ended (t_ns: vehicle time); folds it into the run totals."""
        err = np.abs(np.frombuffer(self._w_err, dtype=np.int64)) if len(self._w_err) else np.zeros(0, np.int64)
        late = np.frombuffer(self._w_late, dtype=np.int64) if len(self._w_late) else np.zeros(0, np.int64)
        cost = np.frombuffer(self._w_cost, dtype=np.int64) if len(self._w_cost) else np.zeros(0, np.int64)
        e50, e99, e999 = _window_percentiles_us(err, (50, 99, 99.9))
        c50, c99 = _window_percentiles_us(cost, (50, 99))
        l99, = _window_percentiles_us(late, (99,))
        now_wall = self._wall()
        now_cpu = self._cpu()
        wall = max(1, now_wall - self._w_begin_wall)
        rec = {
            "t_ns": int(t_ns),
            "ticks": int(cost.size),
            "late_ticks": self._w_late_ticks,
            "period_err_p50_us": e50,
            "period_err_p99_us": e99,
            "period_err_p999_us": e999,
            "period_err_max_us": float(err.max()) / 1000.0 if err.size else 0.0,
            "lateness_p99_us": l99,
            "tick_cost_p50_us": c50,
            "tick_cost_p99_us": c99,
            "tick_cost_max_us": float(cost.max()) / 1000.0 if cost.size else 0.0,
            "load": self._w_cost_sum_ns / wall,
            "cpu_process_pct": 100.0 * (now_cpu - self._w_begin_cpu) / wall,
        }
        for key, values, hist in (("err", err, self._h_err), ("late", late, self._h_late),
                                  ("cost", cost, self._h_cost)):
            if values.size:
                hist += np.bincount(bucket_index(values), minlength=HIST_BUCKETS)
                self._max[key] = max(self._max[key], int(values.max()))
        self.late_ticks += self._w_late_ticks
        self._cost_sum_ns += self._w_cost_sum_ns
        self._w_err = array("q")
        self._w_late = array("q")
        self._w_cost = array("q")
        self._w_late_ticks = 0
        self._w_cost_sum_ns = 0
        self._w_begin_wall = now_wall
        self._w_begin_cpu = now_cpu
        self.last_window = rec
        return rec

    @property
    def current_load(self) -> float:
        """Loop load (busy fraction) of the last complete window, 0 before the first."""
        return 0.0 if self.last_window is None else float(self.last_window["load"])

    def summary(self) -> LoopSummary:
        """Whole-run figures (folds any partial window first)."""
        if len(self._w_cost):
            self.take_window(0)
        wall = max(1, self._wall() - self._t_begin_wall)
        cpu = self._cpu() - self._t_begin_cpu
        thread = self._thread_cpu() - self._t_begin_thread
        n = self.ticks
        denominator = n * self._sxx - self._sx * self._sx
        if n > 1 and denominator > 0:
            # the least-squares slope of start time against tick index: the mean period, robust
            # to a late first or last tick (a stall moves one end, not the slope of the grid)
            mean_period_ms = (n * self._sxy - self._sx * self._sy) / denominator / 1e6
        else:
            mean_period_ms = 0.0
        p = _hist_percentile_us
        return LoopSummary(
            ticks=n,
            late_ticks=self.late_ticks,
            late_fraction=self.late_ticks / n if n else 0.0,
            long_periods=self.long_periods,
            skipped_ticks=self.skipped_ticks,
            mean_period_ms=mean_period_ms,
            period_err_p50_us=p(self._h_err, 50, self._max["err"]),
            period_err_p99_us=p(self._h_err, 99, self._max["err"]),
            period_err_p999_us=p(self._h_err, 99.9, self._max["err"]),
            period_err_max_us=self._max["err"] / 1000.0,
            lateness_p50_us=p(self._h_late, 50, self._max["late"]),
            lateness_p99_us=p(self._h_late, 99, self._max["late"]),
            lateness_p999_us=p(self._h_late, 99.9, self._max["late"]),
            lateness_max_us=self._max["late"] / 1000.0,
            tick_cost_p50_us=p(self._h_cost, 50, self._max["cost"]),
            tick_cost_p99_us=p(self._h_cost, 99, self._max["cost"]),
            tick_cost_max_us=self._max["cost"] / 1000.0,
            load=self._cost_sum_ns / wall,
            cpu_process_pct=100.0 * cpu / wall,
            cpu_loop_thread_pct=100.0 * thread / wall,
            wall_s=wall / 1e9,
        )
