"""The review's fast paths: the direct chunk reader agrees with the mcap library, and the
cache of decoded arrays beside a log is used only while it matches the file."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import orjson
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from common.lockstep import run_lockstep
from common.logs import mcap_read
from common.logs.mcap_read import read_mcap
from common.review import run_cache
from common.review.report import compute_metrics, review
from common.review.run_data import load_run
from common.scenario import load_scenario


@pytest.fixture(scope="module")
def short_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two different short lock-step runs (different delays: different figures)."""
    out = {}
    for name, delay in (("a", 100), ("b", 300)):
        sc = load_scenario("paper-sim", ["duration_s=2", f"link.m2s.delay_ms={delay}",
                                         f"link.s2m.delay_ms={delay}"])
        out[name] = tmp_path_factory.mktemp(f"run-{name}")
        run_lockstep(sc, "proposed", out[name])
    return out


def _library_messages(path: Path) -> dict[str, list[tuple[int, dict]]]:
    """Every message decoded by the mcap library's own reader (the independent path)."""
    topics: dict[str, list[tuple[int, dict]]] = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            topics.setdefault(channel.topic, []).append(
                (message.log_time, orjson.loads(message.data)))
    for msgs in topics.values():
        msgs.sort(key=lambda m: m[0])
    return topics


def test_chunk_reader_matches_the_mcap_library(short_runs: dict[str, Path],
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []
    real = mcap_read._read_chunks
    monkeypatch.setattr(mcap_read, "_read_chunks",
                        lambda *a: calls.append(real(*a)) or calls[-1])
    for role in ("master", "slave"):
        path = short_runs["a"] / f"{role}.mcap"
        contents = read_mcap(path)
        assert calls[-1] is True  # the direct path was taken, not the library fallback
        expected = _library_messages(path)
        assert set(contents.topics) == set(expected)
        for topic, msgs in expected.items():
            assert contents.topics[topic] == msgs, topic
        assert contents.recovered_messages == sum(len(m) for m in expected.values())


def test_tables_hold_what_the_library_decodes(tmp_path: Path) -> None:
    """Topics read as columns give, per field, the values of the library's own messages:
    nulls as NaN or INT_NONE, ragged lists flat with their lengths, rows in log-time
    order even when the file's are not (stable for equal times), and every other topic
    unchanged; on the direct chunk path and on the stream path of a cut file alike."""
    path = tmp_path / "t.mcap"
    rng = np.random.default_rng(3)
    times = rng.permutation(600) * 1000  # out of order across and inside chunks
    times[10] = times[11]  # two messages with one log time
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=3000)
        w.start()
        sid = w.register_schema("s", "jsonschema", b"{}")
        cid = w.register_channel("/rx", "json", sid)
        other = w.register_channel("/other", "json", sid)
        for i, t in enumerate(times):
            msg = {"t": None if i % 7 == 0 else i * 1e-3, "seq": None if i % 11 == 0 else i,
                   "q": [i, -i], "ok": i % 3 == 0, "why": ["stale", "ok"][i % 2],
                   "r": list(range(i % 3))}
            w.add_message(cid, int(t), orjson.dumps(msg), int(t))
            if i % 50 == 0:
                w.add_message(other, int(t), orjson.dumps({"i": i}), int(t))
        w.finish()
    spec = {"t": "f", "seq": "i", "q": "v", "ok": "?", "why": "s", "r": "r"}
    expected = _library_messages(path)
    rows = [m for _, m in expected["/rx"]]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:path.stat().st_size // 2])
    for source in (path, cut):
        contents = read_mcap(source, tables={"/rx": spec})
        table = contents.tables["/rx"]
        as_dicts = read_mcap(source)  # the same file through the message-dict path
        if source == path:
            assert as_dicts.topics["/rx"] == expected["/rx"]
            assert contents.topics["/other"] == expected["/other"]
        else:
            assert not contents.complete and 0 < table["log_time"].size < len(rows)
        assert "/rx" not in contents.topics
        assert table["log_time"].tolist() == [t for t, _ in as_dicts.topics["/rx"]]
        want = [m for _, m in as_dicts.topics["/rx"]]
        n = len(want)
        t_want = np.array([np.nan if m["t"] is None else m["t"] for m in want])
        assert np.array_equal(table["t"], t_want, equal_nan=True)
        assert table["seq"].tolist() == [mcap_read.INT_NONE if m["seq"] is None else m["seq"]
                                         for m in want]
        assert table["q"].shape == (n, 2)
        assert table["q"].tolist() == [[float(x) for x in m["q"]] for m in want]
        assert table["ok"].tolist() == [m["ok"] for m in want]
        assert table["why"].tolist() == [m["why"] for m in want]
        assert table["r#"].tolist() == [len(m["r"]) for m in want]
        assert table["r"].tolist() == [float(x) for m in want for x in m["r"]]


def test_other_layouts_fall_back_to_the_library(tmp_path: Path) -> None:
    """An uncompressed file written by the mcap library reads the same; a chunk whose
    CRC does not match is not trusted by the direct path."""
    path = tmp_path / "plain.mcap"
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE, chunk_size=2000)
        w.start()
        sid = w.register_schema("s", "jsonschema", b"{}")
        cid = w.register_channel("/x", "json", sid)
        for i in range(300):
            w.add_message(cid, i * 1000, orjson.dumps({"t": i * 1e-3, "v": [i, -i]}), i * 1000)
        w.finish()
    contents = read_mcap(path)
    assert contents.complete and contents.topics["/x"] == _library_messages(path)["/x"]
    # flip a byte inside the first chunk's records: its CRC no longer matches
    blob = bytearray(path.read_bytes())
    at = blob.index(b'"v":[150,-150]')
    blob[at + 5] = ord("9")
    path.write_bytes(bytes(blob))
    damaged = read_mcap(path)
    assert not damaged.complete and "damaged" in damaged.note
    assert all(m[1]["v"][0] != 950 for m in damaged.topics["/x"])


def _series_equal(a, b) -> None:
    assert np.array_equal(a.t, b.t)
    assert set(a.series) == set(b.series)
    for key in a.series:
        assert np.array_equal(a.series[key], b.series[key]), key
    assert a.metadata == b.metadata and a.note == b.note
    assert a.extra_topics == b.extra_topics
    assert set(a.tables) == set(b.tables)
    for topic, table in a.tables.items():
        assert set(table) == set(b.tables[topic]), topic
        for name, arr in table.items():
            assert arr.dtype == b.tables[topic][name].dtype, (topic, name)
            assert np.array_equal(arr, b.tables[topic][name]), (topic, name)


def test_cache_is_written_used_and_identical(tmp_path: Path,
                                             short_runs: dict[str, Path]) -> None:
    run = tmp_path / "run"
    shutil.copytree(short_runs["a"], run)
    for f in run.glob(".*.review-cache"):
        f.unlink()
    fresh = load_run(run, cache=False)
    assert not list(run.glob(".*.review-cache"))  # cache=False writes none
    first = load_run(run)  # decodes and writes the caches
    caches = sorted(run.glob(".*.review-cache"))
    assert [c.name for c in caches] == [".master.mcap.review-cache", ".slave.mcap.review-cache"]
    stamp = [c.stat().st_mtime_ns for c in caches]
    second = load_run(run)  # from the caches (left as they were)
    assert [c.stat().st_mtime_ns for c in caches] == stamp
    for a, b in ((fresh.master, first.master), (fresh.master, second.master),
                 (fresh.slave_raw, second.slave_raw)):
        _series_equal(a, b)
    assert review(run) == compute_metrics(fresh)


def test_stale_cache_is_never_used(tmp_path: Path, short_runs: dict[str, Path]) -> None:
    run = tmp_path / "run"
    shutil.copytree(short_runs["a"], run)
    review(run)  # caches of run a
    metrics_b = review(short_runs["b"])
    # replace the logs by run b's, keeping run a's caches and even run a's mtimes
    for role in ("master", "slave"):
        target = run / f"{role}.mcap"
        st = target.stat()
        shutil.copyfile(short_runs["b"] / f"{role}.mcap", target)
        os.utime(target, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert review(run) == metrics_b
    # the same content with a new mtime: the key changes, the cache is rebuilt
    cache = run_cache.cache_path(run / "master.mcap")
    key_before = run_cache.file_key(run / "master.mcap")
    assert run_cache.load(run / "master.mcap", key_before) is not None
    os.utime(run / "master.mcap", ns=(1, 1))
    key_after = run_cache.file_key(run / "master.mcap")
    assert key_after != key_before
    assert run_cache.load(run / "master.mcap", key_after) is None
    assert review(run) == metrics_b
    assert run_cache.load(run / "master.mcap", key_after) is not None
    # a damaged cache is ignored and replaced
    cache.write_bytes(cache.read_bytes()[:100])
    assert review(run) == metrics_b
    assert run_cache.load(run / "master.mcap", key_after) is not None


def test_cut_file_has_no_cache(tmp_path: Path, short_runs: dict[str, Path]) -> None:
    path = tmp_path / "master.mcap"
    blob = (short_runs["a"] / "master.mcap").read_bytes()
    path.write_bytes(blob[:len(blob) // 2])
    assert run_cache.file_key(path) is None
    assert not read_mcap(path).complete


def test_parallel_decode_matches_and_reports_errors(tmp_path: Path, short_runs: dict[str, Path],
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    from common.errors import RunError
    from common.review import run_data

    run = tmp_path / "run"
    shutil.copytree(short_runs["a"], run)
    monkeypatch.setattr(run_data, "PARALLEL_MIN_BYTES", 1 << 40)
    sequential = load_run(run, cache=False)
    monkeypatch.setattr(run_data, "PARALLEL_MIN_BYTES", 0)
    forks = []
    import multiprocessing

    ctx = multiprocessing.get_context("fork")
    monkeypatch.setattr(multiprocessing, "get_context",
                        lambda method: forks.append(method) or ctx)
    parallel = load_run(run, cache=False)
    assert forks == ["fork"]  # the slave's log was decoded by the helper
    _series_equal(sequential.master, parallel.master)
    _series_equal(sequential.slave_raw, parallel.slave_raw)
    # an error in the helper's file reaches the caller as the usual one-line error
    shutil.copyfile(run / "master.mcap", run / "slave.mcap")
    with pytest.raises(RunError, match="no messages on /slave/state"):
        load_run(run, cache=False)

