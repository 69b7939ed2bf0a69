"""MCAP logging layer: round trip, crash tolerance, reader errors, Foxglove schemas."""

from __future__ import annotations

import json
import math
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
import zlib
from pathlib import Path

import jsonschema
import pytest
import zstandard
from mcap.reader import SeekingReader
from mcap.records import Chunk, MessageIndex
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from common.logs import foxglove_schemas as fx
from common.logs.mcap_log import InlineMcapLog, McapLog, bench_logging
from common.logs.mcap_read import McapReadError, read_mcap

ROOT = Path(__file__).resolve().parents[1]

STATE_SCHEMA = {
    "type": "object",
    "properties": {
        "seq": {"type": "integer"},
        "q": {"type": "array", "items": {"type": "number"}},
        "x": {"type": ["number", "null"]},
    },
}


def _write_sample(path: Path, backend: str, n: int = 3000, **kw: object) -> list[dict]:
    msgs = [{"seq": i, "q": [i * 0.001, -i * 0.002], "x": i / 7} for i in range(n)]
    with McapLog(path, {"program": "master", "seed": 7}, backend=backend, **kw) as log:
        a = log.channel("/master/state", "teleop.State", STATE_SCHEMA)
        b = log.channel("/loop/timing", "teleop.Timing", {"type": "object"})
        assert log.channel("/master/state", "teleop.State", STATE_SCHEMA) == a
        for i, m in enumerate(msgs):
            log.write(a, 1_000_000 * i, m)
            if i % 10 == 0:
                log.write_raw(b, 1_000_000 * i + 1, b'{"late_us": %d}' % i)
        # written last, logged 50 ms (within the writer's reorder horizon) before it
        log.write(b, 1_000_000 * (n - 50), {"late_us": float("nan")})
    return msgs


@pytest.mark.parametrize("backend", ["process", "thread"])
def test_round_trip(tmp_path: Path, backend: str) -> None:
    path = tmp_path / "run" / "master.mcap"  # parent dir is created
    msgs = _write_sample(path, backend)
    c = read_mcap(path)
    assert c.complete and "complete file" in c.note
    assert c.recovered_messages == len(msgs) + len(msgs) // 10 + 1
    assert c.schemas["/master/state"] == ("teleop.State", STATE_SCHEMA)
    assert c.schemas["/loop/timing"] == ("teleop.Timing", {"type": "object"})
    assert c.metadata["run"] == {"program": "master", "seed": "7"}
    assert [m for _, m in c.topics["/master/state"]] == msgs
    assert [t for t, _ in c.topics["/master/state"]] == [1_000_000 * i for i in range(len(msgs))]
    timing = c.topics["/loop/timing"]
    # NaN -> null; sorted by log time
    late = timing.index((1_000_000 * (len(msgs) - 50), {"late_us": None}))
    assert timing[late - 1][0] == 1_000_000 * (len(msgs) - 60) + 1
    assert [t for t, _ in timing] == sorted(t for t, _ in timing)
    assert c.library.startswith("teleop-testbed") and c.profile == ""


def _check_indexes(path: Path) -> int:
    """Check the summary against the data: chunk indexes, message indexes, statistics."""
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        counts: dict[int, int] = {}
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset)
            records = list(StreamReader(f, skip_magic=True, emit_chunks=True).records)
            chunk = records[0]
            assert isinstance(chunk, Chunk)
            assert ci.chunk_length == 9 + 8 + 8 + 8 + 4 + 4 + 4 + 8 + len(chunk.data)
            data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
            assert zlib.crc32(data) == chunk.uncompressed_crc
            times = []
            for cid, off in ci.message_index_offsets.items():
                f.seek(off)
                mi = next(StreamReader(f, skip_magic=True).records)
                assert isinstance(mi, MessageIndex) and mi.channel_id == cid
                assert [t for t, _ in mi.records] == sorted(t for t, _ in mi.records)
                for t, o in mi.records:
                    op, ln, ch, _seq, log_time = struct.unpack_from("<BQHIQ", data, o)
                    assert (op, ch, log_time) == (0x05, cid, t)
                    times.append(t)
                counts[cid] = counts.get(cid, 0) + len(mi.records)
            assert (min(times), max(times)) == (ci.message_start_time, ci.message_end_time)
        stats = summary.statistics
        assert stats.channel_message_counts == counts
        assert stats.message_count == sum(counts.values())
        assert stats.chunk_count == len(summary.chunk_indexes)
        # the library's indexed reader: topic filter, time range, reverse order
        some = list(reader.iter_messages(topics=["/master/state"], starting_at=10_000_000,
                                         ending_before=20_000_000))
        assert [m.log_time for _, _, m in some] == [1_000_000 * i for i in range(10, 20)]
        rev = [m.log_time for _, _, m in reader.iter_messages(reverse=True)]
        assert rev == sorted(rev, reverse=True)
        return stats.message_count


@pytest.mark.parametrize("chunk_size", [4096, 1 << 20])
def test_file_structure_is_consistent(tmp_path: Path, chunk_size: int) -> None:
    path = tmp_path / "s.mcap"
    msgs = _write_sample(path, "thread", n=2000, chunk_size=chunk_size)
    assert _check_indexes(path) == len(msgs) + len(msgs) // 10 + 1


def _write_in_order(log: McapLog | InlineMcapLog, n: int) -> None:
    """Messages in log-time order, a second topic registered after the first one's
    messages began (while the inline log's chunk is open), raw payloads and a NaN."""
    a = log.channel("/master/state", "teleop.State", STATE_SCHEMA)
    b = None
    for i in range(n):
        log.write(a, 1_000_000 * i, {"seq": i, "q": [i * 0.001, -i * 0.002], "x": i / 7})
        if i == 7:
            b = log.channel("/loop/timing", "teleop.Timing", {"type": "object"})
        if b is not None and i % 10 == 0:
            log.write_raw(b, 1_000_000 * i + 1, b'{"late_us": %d}' % i)
    assert b is not None
    log.write(b, 1_000_000 * n, {"late_us": float("nan")})


@pytest.mark.parametrize("chunk_size", [4096, 1 << 20])
def test_inline_log_writes_what_mcaplog_writes(tmp_path: Path, chunk_size: int) -> None:
    """The lock-step writers' InlineMcapLog: the same messages, schemas, metadata and a
    consistent index, read back by the mcap library and our reader."""
    n = 2000
    with McapLog(tmp_path / "queued.mcap", {"program": "master"}, backend="thread") as log:
        _write_in_order(log, n)
    with InlineMcapLog(tmp_path / "inline.mcap", {"program": "master"},
                       chunk_size=chunk_size) as inline:
        _write_in_order(inline, n)
        assert inline.channel("/master/state", "teleop.State", STATE_SCHEMA) == 1
        with pytest.raises(ValueError, match="already registered"):
            inline.channel("/master/state", "other", {})
    inline.close()  # idempotent
    assert _check_indexes(tmp_path / "inline.mcap") == n + (n - 10) // 10 + 1
    queued, got = read_mcap(tmp_path / "queued.mcap"), read_mcap(tmp_path / "inline.mcap")
    assert got.complete and got.recovered_messages == n + (n - 10) // 10 + 1
    assert got.topics == queued.topics
    assert got.topics["/loop/timing"][-1] == (1_000_000 * n, {"late_us": None})
    assert got.schemas == queued.schemas and got.metadata == queued.metadata == {
        "run": {"program": "master"}}
    with open(tmp_path / "inline.mcap", "rb") as f:
        chunks = sum(1 for r in StreamReader(f, emit_chunks=True).records
                     if isinstance(r, Chunk))
    assert chunks == (1 if chunk_size > 1 << 19 else pytest.approx(n * 70 / chunk_size,
                                                                    rel=0.3))


def test_inline_log_clamps_an_older_log_time(tmp_path: Path) -> None:
    from log_checks import file_order_messages

    path = tmp_path / "late.mcap"
    with InlineMcapLog(path) as log:
        ch = log.channel("/a", "A", {"type": "object"})
        log.write(ch, 10_000_000, {"i": 0})
        log.write(ch, 5_000_000, {"i": 1})  # older than what is written: clamped
        log.write(ch, 11_000_000, {"i": 2})
    msgs = [(m.log_time, m.publish_time, json.loads(m.data)["i"])
            for _s, _c, m in file_order_messages(path)]
    assert msgs == [(10_000_000, 10_000_000, 0), (10_000_000, 5_000_000, 1),
                    (11_000_000, 11_000_000, 2)]
    assert read_mcap(path).metadata["log_order"]["clamped_log_times"] == "1"


def test_out_of_order_log_times_are_indexed_and_read_sorted(tmp_path: Path) -> None:
    path = tmp_path / "ooo.mcap"
    times = [(i * 7919) % 1000 for i in range(1000)]  # a permutation of 0..999
    with McapLog(path, backend="thread") as log:
        ch = log.channel("/master/state", "S", {"type": "object"})
        for t in times:
            log.write(ch, 1_000_000 * t, {"t": t})
    _check_indexes(path)
    got = read_mcap(path).topics["/master/state"]
    assert [m["t"] for _, m in got] == list(range(1000))


def test_channel_conflict_close_idempotent_and_stats(tmp_path: Path) -> None:
    log = McapLog(tmp_path / "x.mcap", backend="thread")
    ch = log.channel("/a", "A", {"type": "object"})
    with pytest.raises(ValueError, match="/a"):
        log.channel("/a", "B", {"type": "object"})
    for i in range(100):
        log.write(ch, i, {"i": i})
    assert log.stats["messages"] == 100
    log.close()
    log.close()
    log.write(ch, 101, {"i": 101})  # after close: dropped, never raises
    st = log.stats
    assert st["messages"] == 100 and st["dropped"] == 1 and st["bytes"] > 0
    assert read_mcap(tmp_path / "x.mcap").recovered_messages == 100


def test_bounded_queue_drops_instead_of_blocking(tmp_path: Path) -> None:
    log = McapLog(tmp_path / "q.mcap", backend="thread", max_queue=50)
    ch = log.channel("/a", "A", {"type": "object"})
    t0 = time.perf_counter()
    for i in range(5000):
        log.write(ch, i, {"i": i})
    # drops prove the writes did not wait for room; the time bound (loose: a saturated
    # 2-vCPU machine) catches a write that waits for a timeout before dropping: 2 ms
    # per dropped message would already take over 9 s
    assert time.perf_counter() - t0 < 8.0
    log.close()
    st = log.stats
    assert st["dropped"] > 4500
    assert read_mcap(tmp_path / "q.mcap").recovered_messages + st["dropped"] == 5000


def _recovered(path: Path) -> int:
    """Messages a reader recovers from a file being written (0 while it is empty)."""
    try:
        return read_mcap(path).recovered_messages
    except McapReadError:
        return 0


def test_survives_writer_process_death(tmp_path: Path) -> None:
    log = McapLog(tmp_path / "d.mcap", backend="process", flush_interval=0.1)
    ch = log.channel("/a", "A", {"type": "object"})
    for i in range(400):  # 0.4 s of log time: the first half is older than the horizon
        log.write(ch, 1_000_000 * i, {"i": i})
    # wait until the writer has flushed the first messages (it flushes every 0.1 s)
    deadline = time.monotonic() + 30
    while _recovered(tmp_path / "d.mcap") < 100:
        assert time.monotonic() < deadline, "the writer never flushed"
        time.sleep(0.05)
    assert log._proc is not None
    log._proc.kill()
    log._proc.wait()
    for i in range(400, 20000):
        log.write(ch, 1_000_000 * i, {"i": i})  # must not raise or block
    time.sleep(0.3)
    log.close()
    assert log.stats["error"]
    assert read_mcap(tmp_path / "d.mcap").recovered_messages >= 100


def test_truncated_copies_are_recovered(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    # small chunks so that cut points fall between and inside several chunks
    msgs = _write_sample(path, "thread", n=6000, chunk_size=32 * 1024)
    full = read_mcap(path)
    data = path.read_bytes()
    by_seq = {m["seq"]: m for m in msgs}
    last = -1
    for frac in (0.02, 0.15, 0.4, 0.63, 0.9, 0.995):
        cut = tmp_path / f"cut_{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        c = read_mcap(cut)
        assert not c.complete
        assert c.note.startswith("truncated file: recovered") and "complete chunks" in c.note
        got = c.topics.get("/master/state", [])
        assert all(by_seq[m["seq"]] == m for _, m in got)
        seqs = [m["seq"] for _, m in got]
        assert seqs == list(range(len(seqs)))  # a prefix: every complete chunk kept
        assert c.recovered_messages >= last
        last = c.recovered_messages
        if frac >= 0.4:
            assert c.recovered_messages > 0
            assert c.schemas["/master/state"] == ("teleop.State", STATE_SCHEMA)
            assert c.metadata["run"]["program"] == "master"
    # cutting only the summary loses no messages
    assert last == full.recovered_messages
    # a damaged byte in the middle chunk: every intact chunk before it is kept
    with open(path, "rb") as f:
        chunks = SeekingReader(f).get_summary().chunk_indexes
    middle = chunks[len(chunks) // 2]
    broken = bytearray(data)
    broken[middle.chunk_start_offset + middle.chunk_length // 2] ^= 0xFF
    (tmp_path / "broken.mcap").write_bytes(bytes(broken))
    c = read_mcap(tmp_path / "broken.mcap")
    assert not c.complete and c.note.startswith("damaged file"), c.note
    seqs = [m["seq"] for _, m in c.topics["/master/state"]]
    assert 0 < len(seqs) < len(msgs) and seqs == list(range(len(seqs)))


_KILL_WRITER = textwrap.dedent(
    """
    import os, sys, time
    sys.path.insert(0, sys.argv[2])
    from common.logs.mcap_log import McapLog
    log = McapLog(sys.argv[1], {"program": "killme"})
    ch = log.channel("/tick", "Tick", {"type": "object"})
    period = 1_000_000
    t_next = time.monotonic_ns()
    i = 0
    while True:
        log.write(ch, time.time_ns(), {"seq": i})
        if i == 0:
            print(log._proc.pid if log._proc else 0, flush=True)
        i += 1
        t_next += period
        d = t_next - time.monotonic_ns()
        if d > 0:
            time.sleep(d / 1e9)
    """
)


def _proc_gone(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")


def test_sigkill_loses_at_most_about_one_second(tmp_path: Path) -> None:
    script = tmp_path / "writer.py"
    script.write_text(_KILL_WRITER)
    # "group": the program and its writer process die together (worst case);
    # "parent": only the program dies, its writer sees EOF and finishes the file.
    procs = {}
    for kind in ("group", "parent"):
        procs[kind] = subprocess.Popen(
            [sys.executable, str(script), str(tmp_path / f"{kind}.mcap"), str(ROOT)],
            stdout=subprocess.PIPE, text=True, start_new_session=True,
        )
    child_pid = {k: int(p.stdout.readline()) for k, p in procs.items()}  # type: ignore[union-attr]
    time.sleep(2.5)
    kill_ns = time.time_ns()
    os.killpg(procs["group"].pid, signal.SIGKILL)
    procs["parent"].send_signal(signal.SIGKILL)
    for p in procs.values():
        p.wait(5)
    deadline = time.monotonic() + 10
    while not _proc_gone(child_pid["parent"]) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _proc_gone(child_pid["parent"]), "writer process outlived its program"

    for kind in ("group", "parent"):
        c = read_mcap(tmp_path / f"{kind}.mcap")
        ticks = c.topics["/tick"]
        seqs = [m["seq"] for _, m in ticks]
        assert seqs == list(range(len(seqs))), kind
        assert len(seqs) > 1000, (kind, c.note)
        lost_s = (kill_ns - ticks[-1][0]) / 1e9
        print(f"{kind}: {c.note}; newest message {lost_s:.3f} s before the kill")
        assert lost_s < 1.2, (kind, c.note)
        assert c.metadata["run"]["program"] == "killme"
        if kind == "parent":
            assert c.complete, c.note


def test_reader_errors(tmp_path: Path) -> None:
    missing = tmp_path / "nope" / "missing.mcap"
    with pytest.raises(McapReadError, match="not found") as e:
        read_mcap(missing)
    assert str(missing) in str(e.value)

    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"PK\x03\x04 this is a zip file, not mcap" * 10)
    with pytest.raises(McapReadError, match="not an MCAP file") as e:
        read_mcap(bad)
    assert str(bad) in str(e.value)

    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(McapReadError, match="empty") as e:
        read_mcap(empty)
    assert str(empty) in str(e.value)

    cdr = tmp_path / "cdr.mcap"
    with open(cdr, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("pkg/Msg", "ros2msg", b"int32 a")
        cid = w.register_channel("/ros", "cdr", sid)
        w.add_message(cid, 1, b"\x00\x01\x00\x00\x05\x00\x00\x00", 1)
        w.finish()
    with pytest.raises(McapReadError, match="'cdr'") as e:
        read_mcap(cdr)
    assert str(cdr) in str(e.value) and "/ros" in str(e.value)


def test_reader_reads_files_from_the_mcap_library_writer(tmp_path: Path) -> None:
    path = tmp_path / "lib.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("S", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/x", "json", sid)
        for i in range(100):
            w.add_message(cid, 1000 - i, b'{"i": %d}' % i, 1000 - i)
        w.add_metadata("run", {"program": "lib"})
        w.finish()
    c = read_mcap(path)
    assert c.complete and c.recovered_messages == 100
    assert [m["i"] for _, m in c.topics["/x"]] == list(range(99, -1, -1))
    assert c.schemas["/x"] == ("S", {"type": "object"}) and c.metadata["run"]["program"] == "lib"


def _compose(transforms: list[dict], frame: str) -> tuple[float, float, float]:
    """World (x, y, yaw) of ``frame`` by chaining planar transforms."""
    by_child = {t["child_frame_id"]: t for t in transforms}
    chain = []
    while frame in by_child:
        chain.append(by_child[frame])
        frame = by_child[frame]["parent_frame_id"]
    x = y = yaw = 0.0
    for t in reversed(chain):
        tx, ty = t["translation"]["x"], t["translation"]["y"]
        c, s = math.cos(yaw), math.sin(yaw)
        x, y = x + c * tx - s * ty, y + s * tx + c * ty
        r = t["rotation"]
        yaw += 2 * math.atan2(r["z"], r["w"])
    return x, y, yaw


def test_frame_transforms_helper_matches_foxglove_schema() -> None:
    jsonschema.Draft7Validator.check_schema(fx.FRAME_TRANSFORMS_SCHEMA)
    jsonschema.Draft7Validator.check_schema(fx.SCENE_UPDATE_SCHEMA)
    t_ns = 12_345_678_901
    q, lengths = (0.3, -0.7), (0.5, 0.4)
    msg = fx.planar_arm_transforms(
        t_ns, q, lengths, parent_frame="world", base_offset=(1.0, 0.5, 0.0), prefix="slave"
    )
    jsonschema.validate(msg, fx.FRAME_TRANSFORMS_SCHEMA)
    assert fx.FRAME_TRANSFORMS == "foxglove.FrameTransforms"
    assert fx.FRAME_TRANSFORMS_SCHEMA["properties"]["transforms"]["items"]["title"] == (
        "foxglove.FrameTransform"
    )
    for tf in msg["transforms"]:
        assert set(tf) == {"timestamp", "parent_frame_id", "child_frame_id", "translation",
                           "rotation"}
        assert tf["timestamp"] == {"sec": 12, "nsec": 345_678_901}
        assert set(tf["translation"]) == {"x", "y", "z"}
        assert set(tf["rotation"]) == {"x", "y", "z", "w"}
        assert math.isclose(sum(v * v for v in tf["rotation"].values()), 1.0)
    assert msg["transforms"][0]["parent_frame_id"] == "world"
    assert msg["transforms"][-1]["child_frame_id"] == "slave/ee"
    # end effector matches the planar forward kinematics
    x, y, yaw = _compose(msg["transforms"], "slave/ee")
    fk_x = 1.0 + lengths[0] * math.cos(q[0]) + lengths[1] * math.cos(q[0] + q[1])
    fk_y = 0.5 + lengths[0] * math.sin(q[0]) + lengths[1] * math.sin(q[0] + q[1])
    assert math.isclose(x, fk_x, abs_tol=1e-12) and math.isclose(y, fk_y, abs_tol=1e-12)
    assert math.isclose(yaw, q[0] + q[1], abs_tol=1e-12)
    # with a wrong field type the schema rejects it
    bad = fx.planar_arm_transforms(t_ns, q, lengths)
    bad["transforms"][0]["translation"]["x"] = "1.0"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, fx.FRAME_TRANSFORMS_SCHEMA)

    scene = fx.planar_arm_scene_update(t_ns, lengths, prefix="slave")
    jsonschema.validate(scene, fx.SCENE_UPDATE_SCHEMA)
    assert {e["frame_id"] for e in scene["entities"]} == {"slave/link1", "slave/link2"}


def test_foxglove_messages_round_trip_through_log(tmp_path: Path) -> None:
    path = tmp_path / "tf.mcap"
    with McapLog(path, backend="thread") as log:
        ch = log.channel("/tf", fx.FRAME_TRANSFORMS, fx.FRAME_TRANSFORMS_SCHEMA)
        log.write(ch, 1000, fx.planar_arm_transforms(1000, (0.1, 0.2), (0.5, 0.5)))
    c = read_mcap(path)
    assert c.schemas["/tf"] == (fx.FRAME_TRANSFORMS, fx.FRAME_TRANSFORMS_SCHEMA)
    jsonschema.validate(c.topics["/tf"][0][1], c.schemas["/tf"][1])


def test_bench_logging_reports_numbers(tmp_path: Path) -> None:
    """Figures checked against the test's own clock and an equal file written here."""
    n = 3000
    t0 = time.perf_counter()
    r = bench_logging(n, repeats=1, work_iters=20)
    elapsed = time.perf_counter() - t0
    msg = {"t": 0.0, "seq": 0, "q": [0.1, -0.2], "qd": [0.01, 0.02], "tau": [1.5, -0.5],
           "q_hat": [0.1, -0.2], "delay_ms": 12.5, "mode": "run"}
    with McapLog(tmp_path / "same.mcap", {"program": "bench"}, backend="thread") as log:
        ch = log.channel("/bench", "bench.Msg", {"type": "object",
                                                 "properties": {k: {} for k in msg}})
        for _round in range(2):  # the bench writes n messages per round plus n bare writes
            for i in range(n):
                log.write(ch, i * 1000, {**msg, "seq": i})
    size = (tmp_path / "same.mcap").stat().st_size
    assert 0 < r["baseline_us_per_iter"] * n / 1e6 < elapsed
    for backend in ("process", "thread"):
        b = r[backend]
        assert b["dropped"] == 0
        assert all(math.isfinite(v) for v in b.values()), b
        assert 0 < b["tight_us_per_msg"] * n / 1e6 < elapsed  # the bare writes fit the call
        assert 0 <= b["close_s"] < elapsed
        # chunks are cut by the flush clock, so compression (and size) varies with timing
        assert 0.5 * size < b["file_bytes"] < 3 * size, (backend, b["file_bytes"], size)


def test_library_string_names_the_mcap_version_without_importing_the_writer() -> None:
    """The header's library string carries mcap.writer's identifier, computed from the
    package version so that writer processes skip mcap.writer's metadata look-up."""
    import subprocess
    import sys

    from mcap.writer import LIBRARY_IDENTIFIER

    from common.logs.mcap_log import LIBRARY

    assert LIBRARY.endswith(LIBRARY_IDENTIFIER)
    code = "import sys, common.logs.mcap_log; print('mcap.writer' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"


def _interleaved_late_writes(log: McapLog, ticks: int, lag_ticks: int) -> dict[str, int]:
    """Like a real-time program: ``/r/state`` at each tick's time, ``/r/rx`` written in
    the same tick but stamped up to ``lag_ticks`` ms earlier (its arrival time)."""
    state = log.channel("/r/state", "S", {"type": "object"})
    rx = log.channel("/r/rx", "R", {"type": "object"})
    for k in range(ticks):
        t = 1_000_000_000 + 1_000_000 * k
        log.write(state, t, {"k": k})
        if k % 3 == 0:
            log.write(rx, t - 1_000_000 * (k % lag_ticks), {"k": k})
    return {"/r/state": ticks, "/r/rx": len(range(0, ticks, 3))}


@pytest.mark.parametrize("backend", ["process", "thread"])
def test_file_order_is_log_time_order(tmp_path: Path, backend: str) -> None:
    from log_checks import file_order_messages

    path = tmp_path / "o.mcap"
    # small chunks and flushes: many chunk boundaries fall inside the reorder window
    with McapLog(path, backend=backend, chunk_size=8192, flush_interval=0.05) as log:
        written = _interleaved_late_writes(log, 6000, lag_ticks=40)
    msgs = file_order_messages(path)
    times = [m.log_time for _s, _c, m in msgs]
    assert times == sorted(times)
    counts = {topic: sum(1 for _s, c, _m in msgs if c.topic == topic) for topic in written}
    assert counts == written
    # nothing moved: every message keeps its own log time (none was later than the horizon)
    for _s, c, m in msgs:
        k = json.loads(m.data)["k"]
        expect = 1_000_000_000 + 1_000_000 * k - (1_000_000 * (k % 40) if c.topic == "/r/rx"
                                                  else 0)
        assert m.log_time == m.publish_time == expect
    _check_indexes_generic(path, len(msgs))
    assert "log_order" not in read_mcap(path).metadata


def _check_indexes_generic(path: Path, n: int) -> None:
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        stats = reader.get_summary().statistics
        assert stats.message_count == n
        got = [m.log_time for _s, _c, m in reader.iter_messages()]
        assert len(got) == n and got == sorted(got)


def test_message_later_than_the_horizon_keeps_order_and_its_publish_time(
        tmp_path: Path) -> None:
    from log_checks import file_order_messages

    from common.logs.mcap_log import REORDER_HORIZON_NS

    path = tmp_path / "late.mcap"
    with McapLog(path, backend="thread", chunk_size=4096) as log:
        ch = log.channel("/a", "A", {"type": "object"})
        for i in range(2000):  # 2 s of log time, many chunks already written
            log.write(ch, 1_000_000 * i, {"i": i})
        log.write(ch, 5, {"i": -1})  # far older than anything in the reorder window
    msgs = file_order_messages(path)
    times = [m.log_time for _s, _c, m in msgs]
    assert times == sorted(times)
    pos = next(j for j, (_s, _c, m) in enumerate(msgs) if json.loads(m.data)["i"] == -1)
    late = msgs[pos][2]
    assert late.publish_time == 5
    # logged at the newest time already written, which is at least a horizon old
    assert late.log_time == msgs[pos - 1][2].log_time
    assert 0 < late.log_time <= 1_999_000_000 - REORDER_HORIZON_NS
    c = read_mcap(path)
    assert c.metadata["log_order"]["clamped_log_times"] == "1"
    assert len(c.topics["/a"]) == 2001


def test_crash_leaves_completed_chunks_in_log_time_order(tmp_path: Path) -> None:
    from log_checks import step_backs

    code = textwrap.dedent(f"""
        import os, signal, sys, time
        sys.path.insert(0, {str(ROOT)!r})
        sys.path.insert(0, {str(ROOT / 'tests')!r})
        from common.logs.mcap_log import McapLog
        from test_mcap_log import _interleaved_late_writes
        log = McapLog(sys.argv[1], flush_interval=0.1)
        _interleaved_late_writes(log, 3000, lag_ticks=20)
        time.sleep(1.0)
        os.killpg(0, signal.SIGKILL)
    """)
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "k.mcap")],
                   start_new_session=True, timeout=60)
    c = read_mcap(tmp_path / "k.mcap")
    assert not c.complete and c.recovered_messages > 0
    n, back = step_backs(tmp_path / "k.mcap", truncated_ok=True)
    assert n == c.recovered_messages and back == []
