"""The review's network and loop metrics (``common.review.network``) on hand-built tables.

Every expected figure is worked out by hand from a few rows: percentiles by numpy's
linear interpolation rule (rank p/100 (n-1)), losses by listing the sequence numbers.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from common.review import network
from common.review.run_data import RX_TABLE
from tests.synthetic_run import run, side


def rx_table(t, seq, accepted, reason, delay_s=None) -> dict[str, np.ndarray]:
    n = len(t)
    return {"t": np.asarray(t, dtype=float), "seq": np.asarray(seq, dtype=np.int64),
            "k": np.asarray(seq, dtype=np.int64), "t_send_ns": np.zeros(n, np.int64),
            "t_recv_ns": np.zeros(n, np.int64),
            "delay_s": np.asarray(delay_s if delay_s is not None else [0.1] * n, dtype=float),
            "accepted": np.asarray(accepted, dtype=bool),
            "reason": np.asarray(reason, dtype=object)}


def loop_rows(t, lateness, missed) -> dict[str, np.ndarray]:
    return {"t": np.asarray(t, dtype=float), "k": np.arange(len(t)),
            "lateness_us": np.asarray(lateness, dtype=float),
            "missed": np.asarray(missed, dtype=bool), "send_us": np.zeros(len(t))}


def test_in_window_keeps_rows_within_a_nanosecond_of_the_bounds() -> None:
    table = {"t": np.array([0.0, 1.0 - 5e-10, 1.0 - 2e-9, 1.5, 2.0 + 5e-10, 2.0 + 2e-9]),
             "x": np.arange(6), "ragged": np.arange(2)}
    cut = network.in_window(table, (1.0, 2.0))
    assert cut["x"].tolist() == [1, 3, 4]
    assert "ragged" not in cut  # a column of another length cannot be cut row by row
    assert network.in_window(table, (-1.0, 3.0)) is table  # nothing to cut


def test_percentiles_of_five_delays() -> None:
    # numpy's default: rank p/100 * (n - 1); p99 of 1..5 is 4 + 0.96 * (5 - 4)
    got = network._pcts(np.array([5.0, 1.0, 3.0, 2.0, 4.0]), scale=2.0)
    assert got == {"p50": 6.0, "p99": pytest.approx(9.92), "max": 10.0, "mean": 6.0, "n": 5}
    assert network._pcts(np.array([2.0]))["p99"] == 2.0  # scale defaults to 1
    empty = network._pcts(np.zeros(0))
    assert empty["n"] == 0 and set(empty) == {"p50", "p99", "max", "mean", "n"}
    assert all(math.isnan(empty[k]) for k in ("p50", "p99", "max", "mean"))


def test_loop_summary_of_101_ticks() -> None:
    # lateness 0..100 us: p50 50, p99 99, p99.9 99.9 (rank 99.9), max 100; 4 ticks missed
    missed = np.zeros(101, dtype=bool)
    missed[[3, 10, 50, 99]] = True
    got = network.loop_summary(loop_rows(np.arange(101) * 1e-3, np.arange(101), missed))
    assert got["lateness_p50_us"] == 50.0
    assert got["lateness_p99_us"] == pytest.approx(99.0)
    assert got["lateness_p999_us"] == pytest.approx(99.9)
    assert got["lateness_max_us"] == 100.0
    assert got["missed_ticks"] == 4
    assert got["missed_frac"] == pytest.approx(4 / 101)


def test_loop_summary_of_no_ticks() -> None:
    got = network.loop_summary(loop_rows([], [], []))
    assert got["missed_ticks"] == 0 and got["missed_frac"] == 0.0
    assert all(math.isnan(got[k]) for k in ("lateness_p50_us", "lateness_p99_us",
                                            "lateness_p999_us", "lateness_max_us"))


def test_rx_summary_counts_losses_up_to_the_newest_accepted() -> None:
    # peer sent 0..9; arrivals: 0 ok, 2 ok, 2 duplicate, 3 duplicate (its first copy
    # never came: still intact), 1 stale (late but intact), 4 and 5 corrupt (not
    # intact), 6 ok, 9 too_old (beyond the newest accepted: not counted)
    rx = rx_table(t=range(9), seq=[0, 2, 2, 3, 1, 4, 6, 9, 5],
                  accepted=[True, True, False, False, False, False, True, False, False],
                  reason=["", "", "duplicate", "duplicate", "stale", "corrupt", "",
                          "too_old", "corrupt"])
    got = network.rx_summary(rx, peer_sent=10)
    # newest accepted 6; intact in 0..6, each once: {0, 1, 2, 3, 6}; lost: 4 and 5
    assert got == {"sent": 10, "received": 9, "rejected": 6,
                   "rejected_by": {"corrupt": 2, "duplicate": 2, "stale": 1, "too_old": 1},
                   "lost": 2}


def test_rx_summary_with_nothing_accepted() -> None:
    rx = rx_table(t=[0, 1], seq=[0, 1], accepted=[False, False], reason=["auth", "auth"])
    got = network.rx_summary(rx, peer_sent=3)
    assert got["lost"] == 0 and got["rejected_by"] == {"auth": 2} and got["received"] == 2
    none = network.rx_summary(network.empty_rx(), peer_sent=0)
    assert none == {"sent": 0, "received": 0, "rejected": 0, "rejected_by": {}, "lost": 0}


def test_rx_summary_counts_a_negative_seq_as_not_arrived() -> None:
    # a stale copy with seq -1 (never sent) must not count as an arrival of 0..newest
    rx = rx_table(t=[0, 1, 2], seq=[-1, 1, 2], accepted=[False, True, True],
                  reason=["stale", "", ""])
    assert network.rx_summary(rx, peer_sent=3)["lost"] == 1  # 0 never arrived


def test_empty_rx_has_every_column_and_no_rows() -> None:
    empty = network.empty_rx()
    assert set(RX_TABLE) <= set(empty)
    assert all(empty[k].shape[0] == 0 for k in RX_TABLE)


def test_loop_table_reads_the_role_topic_or_the_legacy_one() -> None:
    rows = loop_rows([0.0], [1.0], [False])
    assert network.loop_table(side([0.0], tables={"/master/loop": rows}), "master") is rows
    assert network.loop_table(side([0.0], tables={"/loop/timing": rows}), "slave") is rows
    assert network.loop_table(side([0.0], tables={"/slave/loop": rows}), "master") is None


def _networked_run(path: Path | str = "no-such-run-folder"):
    t = np.arange(10) * 0.1  # 0.0 .. 0.9
    m_rx = rx_table(t=[0.2, 0.3, 0.4, 0.5], seq=[0, 1, 2, 3],
                    accepted=[True, True, True, False], reason=["", "", "", "corrupt"],
                    delay_s=[0.1, 0.3, np.nan, 9.0])
    s_rx = rx_table(t=[0.1, 0.6, 0.95], seq=[0, 2, 3], accepted=[True, True, True],
                    reason=["", "", ""], delay_s=[0.2, 0.4, 0.6])
    master = side(t, tables={"/master/rx": m_rx, "/master/loop": loop_rows(
        t, np.arange(10) * 10.0, [k == 7 for k in range(10)])})
    # the slave ticks half a tick off the master (-0.05 .. 1.05 s) and logged its loop
    # only before the windows below
    t_slave = np.arange(12) * 0.1 - 0.05
    slave = side(t_slave, tables={"/slave/rx": s_rx,
                                  "/slave/loop": loop_rows([0.0, 0.05], [5.0, 5.0],
                                                           [True, True])})
    return run(master, slave, path)


def test_network_metrics_per_direction_and_role() -> None:
    got = network.network_metrics(_networked_run(), (0.15, 0.75))
    # the master receives s2m: accepted finite delays in the window: 0.1, 0.3
    assert got["delay_s2m"]["n"] == 2 and got["delay_s2m"]["mean"] == pytest.approx(0.2)
    assert got["delay_s2m"]["max"] == pytest.approx(0.3)
    # the slave receives m2s: in the window only the arrival at 0.6
    assert got["delay_m2s"] == {"p50": 0.4, "p99": 0.4, "max": 0.4, "mean": 0.4, "n": 1}
    # loop: the master's ticks 0.2 .. 0.7 (6 ticks, one missed); the slave logged none
    assert set(got["loop"]) == {"master"}
    assert got["loop"]["master"]["missed_ticks"] == 1
    assert got["loop"]["master"]["lateness_max_us"] == 70.0
    # sent: ticks of the peer in the window: the slave's 0.15 .. 0.75 (7), the
    # master's 0.2 .. 0.7 (6)
    assert got["messages"]["master"]["sent"] == 7
    assert got["messages"]["slave"]["sent"] == 6
    assert got["messages"]["master"]["rejected_by"] == {"corrupt": 1}
    assert got["messages"]["master"]["lost"] == 0
    assert got["messages"]["slave"]["received"] == 1
    assert got["messages"]["slave"]["lost"] == 2  # newest accepted 2: 0 and 1 not in window
    assert "relay" not in got


def test_network_metrics_counts_the_sent_ticks_on_the_window_bounds() -> None:
    got = network.network_metrics(_networked_run(), (0.2, 0.7))
    assert got["messages"]["slave"]["sent"] == 6  # the master's 0.2 and 0.7 included
    got = network.network_metrics(_networked_run(), (0.15, 0.75))
    assert got["messages"]["master"]["sent"] == 7  # the slave's 0.15 and 0.75 included


def test_lockstep_runs_get_no_network_metrics() -> None:
    t = np.arange(3) * 0.1
    assert network.network_metrics(run(side(t), side(t)), (0.0, 1.0)) == {}


def test_one_side_without_rx_counts_as_receiving_nothing() -> None:
    t = np.arange(4) * 0.1
    s_rx = rx_table(t=[0.1], seq=[0], accepted=[True], reason=[""], delay_s=[0.25])
    got = network.network_metrics(run(side(t), side(t, tables={"/slave/rx": s_rx})),
                                  (0.0, 1.0))
    assert got["delay_s2m"]["n"] == 0
    assert got["messages"]["master"] == {"sent": 4, "received": 0, "rejected": 0,
                                         "rejected_by": {}, "lost": 0}
    assert got["delay_m2s"]["p50"] == 0.25
    assert got["loop"] == {}


def test_relay_figures_without_the_model(tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "relay.mcap").write_bytes(b"")
    seen = []

    def fake_stats(path):
        seen.append(Path(path))
        return {"complete": False,
                "m2s": {"packets": 5, "model": {"kind": "constant"}},
                "s2m": {"packets": 7, "model": {"kind": "jitter"}}}

    monkeypatch.setattr("common.review.relay_log.relay_stats", fake_stats)
    got = network.network_metrics(_networked_run(tmp_path), (0.0, 1.0))
    assert seen == [tmp_path / "relay.mcap"]
    assert got["relay"] == {"m2s": {"packets": 5}, "s2m": {"packets": 7}, "complete": False}


def test_a_broken_relay_log_is_reported_not_raised(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "relay.mcap").write_bytes(b"")

    def broken(path):
        raise ValueError("relay.mcap: bad magic")

    monkeypatch.setattr("common.review.relay_log.relay_stats", broken)
    got = network.network_metrics(_networked_run(tmp_path), (0.0, 1.0))
    assert got["relay"] == {"error": "relay.mcap: bad magic"}
