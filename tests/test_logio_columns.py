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
