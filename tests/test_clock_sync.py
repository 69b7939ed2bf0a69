"""NTP-style offset estimation: synthetic asymmetric jitter, and a real Zenoh exchange."""

from __future__ import annotations

import random

import pytest

from common.net.clock_sync import ClockSyncClient, ClockSyncServer, OffsetEstimator
from common.net.zenoh_io import close_session, free_port, make_config, open_session

US = 1_000


def exchanges(offset_ns: int, n: int, seed: int = 1):
    """Synthetic (t1, t2, t3, t4): forward path slow and jittery, return path quick."""
    rng = random.Random(seed)
    t = 1_700_000_000_000_000_000
    for _ in range(n):
        t += 10_000 * US
        fwd = 80 * US + int(rng.expovariate(1 / (600 * US)))
        back = 80 * US + int(rng.expovariate(1 / (40 * US)))
        proc = 10 * US + int(rng.random() * 20 * US)
        t1 = t
        t2 = t1 + fwd + offset_ns  # server clock = client clock + offset
        t3 = t2 + proc
        t4 = t3 - offset_ns + back
        yield t1, t2, t3, t4


@pytest.mark.parametrize("true_offset", [0, 3_700 * US, -250_000 * US])
def test_recovers_offset_within_uncertainty(true_offset: int) -> None:
    est = OffsetEstimator(window=64)
    naive = []
    for t1, t2, t3, t4 in exchanges(true_offset, 200):
        assert est.add(t1, t2, t3, t4)
        naive.append(((t2 - t1) + (t3 - t4)) / 2)
    assert est.n == 64
    err = abs(est.offset_ns - true_offset)
    assert err <= est.uncertainty_ns
    assert est.uncertainty_ns < 200 * US  # min round trip ~ 160 us plus a little jitter
    # the plain mean is biased by the asymmetry by far more than the filtered estimate
    mean_err = abs(sum(naive[-64:]) / 64 - true_offset)
    assert mean_err > 2 * err
    s = est.summary()
    assert s["offset_ns"] == est.offset_ns and s["delay_ns"] == est.delay_ns


def test_formula_on_one_exchange() -> None:
    est = OffsetEstimator()
    # offset 1000, forward 300, back 100, server holds 50
    est.add(0, 1300, 1350, 450)
    assert est.offset_ns == 1100  # biased by (300 - 100) / 2 = 100, within +-200
    assert est.delay_ns == 400 and est.uncertainty_ns == 200


def test_rejects_inconsistent_and_window_slides() -> None:
    est = OffsetEstimator(window=3)
    assert not est.add(100, 0, 50, 90)  # t4 < t1
    assert not est.add(0, 100, 50, 200)  # t3 < t2
    assert not est.add(0, 10, 500, 100)  # negative round trip
    assert est.rejected == 3 and est.n == 0
    with pytest.raises(ValueError):
        _ = est.offset_ns
    est.add(0, 5, 5, 10)  # delay 10 (best), offset 0
    for i in range(3):
        est.add(0, 1000 + 50, 1050, 100 + i)  # delay 100+i
    assert est.n == 3 and est.delay_ns == 100  # the best one slid out of the window


@pytest.mark.net
def test_zenoh_exchange_on_one_host() -> None:
    port = free_port()
    server_s = open_session(make_config(listen=[f"tcp/127.0.0.1:{port}"]))
    client_s = open_session(make_config(connect=[f"tcp/127.0.0.1:{port}"]))
    server = ClockSyncServer(server_s, key="test/clock")
    try:
        client = ClockSyncClient(client_s, key="test/clock", window=32)
        est = client.sync(n=20, interval_s=0.002, timeout_s=2.0)
        assert est.n >= 10 and server.served >= est.n
        # same CLOCK_REALTIME on both sides: true offset is 0
        assert abs(est.offset_ns) <= est.uncertainty_ns
        assert est.uncertainty_ns < 20_000 * US
    finally:
        server.close()
        close_session(client_s)
        close_session(server_s)


@pytest.mark.net
def test_client_without_server_times_out() -> None:
    s = open_session(make_config())
    try:
        with pytest.raises(TimeoutError):
            ClockSyncClient(s, key="test/clock/nobody").sync(n=2, interval_s=0.0, timeout_s=0.2)
    finally:
        close_session(s)


@pytest.mark.net
def test_authenticated_clock_sync_admits_the_master_alone(tmp_path) -> None:
    """With the per-run secret the slave's clock-sync server answers the master's
    credentials only: a client without credentials, or with the relay's or the slave's,
    gets no reply (so none can skew the offset the delay measurement rests on)."""
    from common.net.auth import apply_sync_auth, create_run_auth

    auth = create_run_auth(tmp_path / "auth")
    port = free_port()
    cfg = make_config(listen=[f"tcp/127.0.0.1:{port}"])
    apply_sync_auth(cfg, auth, "slave")
    server_s = open_session(cfg)
    server = ClockSyncServer(server_s, key="test/clock")
    try:
        for who in (None, "relay", "slave", "master"):
            cfg = make_config(listen=[], connect=[f"tcp/127.0.0.1:{port}"])
            if who is not None:
                apply_sync_auth(cfg, auth, who)
            try:
                client_s = open_session(cfg)
            except Exception:  # refused at the handshake: nothing to query
                assert who != "master"
                continue
            served = server.served
            try:
                client = ClockSyncClient(client_s, key="test/clock")
                if who == "master":
                    assert client.sync(n=5, interval_s=0.002, timeout_s=2.0).n >= 3
                    assert server.served > served
                else:
                    with pytest.raises(TimeoutError):
                        client.sync(n=3, interval_s=0.0, timeout_s=0.3)
                    assert server.served == served  # no query of theirs reached it
            finally:
                close_session(client_s)
    finally:
        server.close()
        close_session(server_s)
