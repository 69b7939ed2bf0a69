"""The relay's log read back (``common.review.relay_log.relay_stats``) from a small
``relay.mcap`` written here with the relay's own record layout (``netem.relay``'s
``_write_packet``): five packets of chosen fates, whose figures are worked out by hand.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import pytest

from common.logs.mcap_log import McapLog
from common.review import relay_log, run_cache
from netem.relay import PACKET_SCHEMA, STATS_SCHEMA

MS = 1_000_000
T = 1_700_000_000_000_000_000


def packet(index: int, delays_ms: list[float], released: int, errors_us: list[int],
           decodable: bool = True, dropped: bool = False) -> dict:
    intended = [T + index * MS + int(d * MS) for d in delays_ms][:released]
    actual = [i + e * 1000 for i, e in zip(intended, errors_us, strict=True)]
    return {"index": index, "seq": index if decodable else None, "t_send_ns": T,
            "t_arrival_ns": T + index * MS, "size_bytes": 60, "decodable": decodable,
            "dropped": dropped, "duplicated": len(delays_ms) > 1, "copies": len(delays_ms),
            "delay_ns": [int(d * MS) for d in delays_ms], "intended_release_ns": intended,
            "actual_release_ns": actual, "release_error_ns": [e * 1000 for e in errors_us],
            "unreleased": len(delays_ms) - released if not dropped else 0}


#: m2s: a duplicate of which the run's end left the second copy (90 ms) unreleased (80 ms,
#: released 4 us late), a plain packet (50 ms; 3 us), a dropped one, a duplicate (40 and
#: 60 ms; 1 and 5 us), an undecodable one (70 ms; 2 us)
M2S = [packet(0, [80, 90], 1, [4]), packet(1, [50], 1, [3]),
       packet(2, [], 0, [], dropped=True), packet(3, [40, 60], 2, [1, 5]),
       packet(4, [70], 1, [2], decodable=False)]


def same(a: dict, b: dict) -> bool:
    """Equal figures, NaN equal to NaN (as JSON text)."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def write_log(path: Path, final: dict | None) -> Path:
    log = McapLog(path, metadata={"program": "relay"}, backend="thread")
    m2s = log.channel("/link/m2s", "teleop.RelayPacket", PACKET_SCHEMA)
    log.channel("/link/s2m", "teleop.RelayPacket", PACKET_SCHEMA)
    for k, p in enumerate(M2S):
        log.write(m2s, T + k * MS, p)
    if final is not None:
        st = log.channel("/relay/stats", "teleop.RelayStats", STATS_SCHEMA)
        log.write(st, T + 10 * MS, final)
    log.close()
    return path


def test_the_figures_of_each_direction(tmp_path: Path) -> None:
    final = {"m2s": {"oversized": 3}, "s2m": {"received": 0}}
    path = write_log(tmp_path / relay_log.LOG_NAME, final)
    with warnings.catch_warnings():  # an empty direction's figures are NaN, not warned
        warnings.simplefilter("error")
        got = relay_log.relay_stats(tmp_path, cache=False)  # the run folder: its relay.mcap
    assert not run_cache.cache_path(path, "review-summary").exists()  # cache=False
    assert got["complete"] is True and got["final"] == final
    m = got["m2s"]
    assert {k: m[k] for k in ("packets", "delivered", "dropped", "duplicated",
                              "undecodable", "unreleased", "oversized")} == {
        "packets": 5, "delivered": 5, "dropped": 1, "duplicated": 2, "undecodable": 1,
        "unreleased": 1, "oversized": 3}
    # release errors 4, 3, 1, 5, 2 us: p50 3, p99 at rank 3.96 of the sorted 1..5
    assert m["release_err_p50_us"] == pytest.approx(3.0)
    assert m["release_err_p99_us"] == pytest.approx(4.96)
    assert m["release_err_max_us"] == pytest.approx(5.0)
    # the configured delay of the released copies: 80, 50, 40, 60, 70 ms (not the 90)
    assert m["delay_mean_ms"] == pytest.approx(60.0, rel=1e-12)
    assert m["delay_std_ms"] == pytest.approx(math.sqrt((400 + 100 + 400 + 0 + 100) / 5),
                                              rel=1e-12)
    s = got["s2m"]  # no packet
    assert {k: s[k] for k in ("packets", "delivered", "dropped", "duplicated",
                              "undecodable", "unreleased", "oversized")} == dict.fromkeys(
        ("packets", "delivered", "dropped", "duplicated", "undecodable", "unreleased",
         "oversized"), 0)
    assert all(math.isnan(s[k]) for k in ("release_err_p50_us", "release_err_p99_us",
                                          "release_err_max_us", "delay_mean_ms",
                                          "delay_std_ms"))
    assert same(relay_log.relay_stats(path, cache=False), got)  # the file itself


def test_without_the_final_stats(tmp_path: Path) -> None:
    path = write_log(tmp_path / "relay.mcap", None)  # a relay killed before its stats
    got = relay_log.relay_stats(path, cache=False)
    assert got["final"] is None
    assert got["m2s"]["oversized"] == 0 and got["s2m"]["oversized"] == 0
    assert got["m2s"]["packets"] == 5


def test_the_figures_are_cached_beside_a_complete_log(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    path = write_log(tmp_path / "relay.mcap", {"m2s": {}, "s2m": {}})
    first = relay_log.relay_stats(path)
    assert run_cache.cache_path(path, "review-summary").exists()
    reads = []
    plain = relay_log._read_relay_stats
    monkeypatch.setattr(relay_log, "_read_relay_stats",
                        lambda p: reads.append(p) or plain(p))
    assert same(relay_log.relay_stats(path), first) and reads == []  # from the cache
    assert same(relay_log.relay_stats(path, cache=False), first) and reads == [path]
