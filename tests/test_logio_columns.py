"""The reader's column path (logio/columns.py) and message iteration (logio/reader.py) leave the
process's garbage collector as they found it: on or off, the same thresholds, also in the middle
of a read (docs/architecture.md, "The logs"). A real MCAP file of several chunks, written by
logio.writer.McapWriter."""

from __future__ import annotations

import gc

import orjson
import pytest

from logio.columns import read_columns_detailed, read_series
from logio.reader import iter_messages, open_log
from logio.writer import McapWriter

TOPIC = "/test/values"
N = 3000


@pytest.fixture(scope="module")
def log_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("logio") / "values.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f, library="test", chunk_span_ns=200_000_000)
        cid = w.json_channel(TOPIC, {"title": "values", "type": "object"})
        for k in range(N):
            t_ns = 1_000_000 * k
            w.add(cid, t_ns, t_ns, orjson.dumps({"x": 0.5 * k, "v": [k, 2 * k, 3 * k], "n": k}))
        w.finish()
    with open_log(path) as log:
        assert len(log.summary.chunk_indexes) >= 10  # a read that crosses many chunks
    return path


@pytest.fixture(params=[True, False], ids=["gc-on", "gc-off"])
def gc_state(request):
    was_enabled, thresholds = gc.isenabled(), gc.get_threshold()
    if request.param:
        gc.enable()
    else:
        gc.disable()
    try:
        yield request.param
    finally:
        gc.set_threshold(*thresholds)
        if was_enabled:
            gc.enable()
        else:
            gc.disable()


def test_reading_columns_leaves_the_collector_as_it_found_it(log_path, gc_state):
    thresholds = gc.get_threshold()
    got = read_columns_detailed(log_path, {TOPIC: ("x", "v", "n")})
    assert got.fast_topics == {TOPIC}  # the fast column path ran
    assert got.columns[TOPIC]["n"].tolist() == list(range(N))
    assert (gc.isenabled(), gc.get_threshold()) == (gc_state, thresholds)
    slow = read_series(log_path, TOPIC, ("x", "v", "n"))
    assert (slow["x"] == got.columns[TOPIC]["x"]).all() and slow["v"].shape == (N, 3)
    assert (gc.isenabled(), gc.get_threshold()) == (gc_state, thresholds)


def test_iterating_messages_never_switches_the_collector(log_path, gc_state):
    thresholds = gc.get_threshold()
    seen = set()
    count = 0
    for _, _, _, payload in iter_messages(log_path, TOPIC):
        count += 1
        if count % 250 == 0:
            seen.add((gc.isenabled(), gc.get_threshold()))
        assert isinstance(payload, dict)
    assert count == N
    assert seen == {(gc_state, thresholds)}
    assert (gc.isenabled(), gc.get_threshold()) == (gc_state, thresholds)


@pytest.mark.parametrize("odd", [[1.0, 2.0], 7.0, "abc", {"a": 1}, None],
                         ids=["short-vector", "number", "string", "object", "null"])
def test_a_vector_field_irregular_in_one_message_is_read_by_read_series(tmp_path, odd):
    """One message whose 3-vector field is something else: the fast path gives the topic up, and
    the columns are read_series' answer (not the fast path's guess)."""
    path = tmp_path / "odd.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f, library="test", chunk_span_ns=200_000_000)
        cid = w.json_channel(TOPIC, {"title": "values", "type": "object"})
        for k in range(400):
            t_ns = 1_000_000 * k
            v = odd if k == 250 else [k, 2 * k, 3 * k]
            w.add(cid, t_ns, t_ns, orjson.dumps({"x": 0.5 * k, "v": v}))
        w.finish()
    got = read_columns_detailed(path, {TOPIC: ("x", "v")})
    assert TOPIC not in got.fast_topics
    with open_log(path) as log:
        want = read_series(log, TOPIC, ("x", "v"))
    assert set(got.columns[TOPIC]) == set(want)
    for key, col in want.items():
        assert col.dtype == got.columns[TOPIC][key].dtype and col.shape == got.columns[TOPIC][key].shape, key
        assert [repr(x) for x in col.ravel()] == [repr(x) for x in got.columns[TOPIC][key].ravel()], key


def test_regular_vectors_take_the_fast_path_with_read_series_values(log_path):
    got = read_columns_detailed(log_path, {TOPIC: ("x", "v", "n")})
    assert TOPIC in got.fast_topics
    with open_log(log_path) as log:
        want = read_series(log, TOPIC, ("x", "v", "n"))
    for key, col in want.items():
        assert (col == got.columns[TOPIC][key]).all(), key
    assert got.columns[TOPIC]["v"].shape == (N, 3)
