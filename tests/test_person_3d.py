"""A person in the loop on a 3-D arm: the live operator's task-space hand on the Panda.

A scripted live run of the bundled ``panda-live`` scenario in lock-step (1.3 s, 100 ms
each way): the tip moves toward the person's target while the clutch is engaged and stays
in the workspace box; tau_op is J^T F of the bounded task-space spring-damper (checked
against Pinocchio's own Jacobian, not the code under test); stale input lets go within
timeout + ramp, a released clutch gives zero; out-of-workspace targets are rejected and
counted; the recorded run replays to the same tau_op at every tick. The sources' 3-D
mappings (Twist linear x, y, z; the gamepad's sticks) and the page's feedback too.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from mcap.reader import make_reader

from common.control.hand import LiveHand, LiveHandParams, OperatorInput, TaskSpaceHand
from common.errors import ScenarioError
from common.lockstep import run_lockstep
from common.realtime.operator_sources.foxglove_input import twist_to_velocity
from common.realtime.operator_sources.gamepad import TASK_AXES, TASK_SIGNS, gamepad_setpoint
from common.scenario import load_scenario
from common.world.live_operator import InputMailbox, LiveConfig, LiveOperator

DT = 1e-3
TIMEOUT_S, RAMP_S = 0.2, 0.1
K, D, F_MAX = 300.0, 30.0, 20.0
START = [0.4751, 0.0, 0.5939]  # about the Panda's tip at q0 [m]
GOAL = [0.575, 0.05, 0.55]  # 10 cm out, 5 cm aside, 4.4 cm down
OUTSIDE = [[0.35, 0.575, 0.05, -0.2, 1], [0.45, 2.0, 0.0, 0.5, 1]]  # below the base, far
SCRIPT = ([[0.05, *START, 1]] + [[round(0.1 * k, 2), *GOAL, 1] for k in range(1, 7)]
          + OUTSIDE + [[1.0, *GOAL, 1], [1.1, *GOAL, 0]])
DURATION = 1.3


def _topic(path: Path, topic: str) -> list[dict]:
    with path.open("rb") as f:
        return [json.loads(m.data) for _s, _c, m in make_reader(f).iter_messages(topics=[topic])]


def _overrides(script: list[list[float]]) -> list[str]:
    return [f"duration_s={DURATION}", f"operator.script={sorted(script)}"]


@pytest.fixture(scope="module")
def panda_live(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("panda-live") / "run"
    run_lockstep(load_scenario("panda-live", _overrides(SCRIPT)), "proposed", out)
    return out


@pytest.fixture(scope="module")
def states(panda_live: Path) -> dict[str, np.ndarray]:
    msgs = _topic(panda_live / "master.mcap", "/master/state")
    return {k: np.array([m[k] for m in msgs]) for k in ("t", "q", "qd", "tau_ext")}


@pytest.fixture(scope="module")
def pin_arm() -> tuple[pin.Model, pin.Data, int]:
    """The Panda in Pinocchio, built here from the scenario's URDF (independently of the
    arm model the hand uses)."""
    model = load_scenario("panda-live").arm_model
    m = pin.buildModelFromUrdf(model.urdf_path)
    if model.locked_joints:  # the fingers, locked at zero
        lock = [m.getJointId(name) for name in model.locked_joints]
        m = pin.buildReducedModel(m, lock, pin.neutral(m))
    return m, m.createData(), m.getFrameId(model.tip_link)


def _tip(arm: tuple[pin.Model, pin.Data, int], q: np.ndarray) -> np.ndarray:
    m, d, frame = arm
    pin.framesForwardKinematics(m, d, q)
    return d.oMf[frame].translation.copy()


def test_panda_live_is_bundled_and_in_task_space() -> None:
    sc = load_scenario("panda-live")
    op = LiveOperator(LiveConfig(**{k: v for k, v in sc.operator.items() if k != "kind"}))
    op.attach_arm(sc.arm_model)
    assert op.task_space and op.live.m == 3 and op.live.n == 7
    lo, hi = op.live.p.q_min, op.live.p.q_max
    # the Panda's reach is 855 mm (its datasheet): the default box is about that wide
    assert all(0.7 < -lo[i] < 1.0 and 0.7 < hi[i] < 1.0 for i in (0, 1))
    assert lo[2] == 0.0 and 1.0 < hi[2] < 1.3  # above the base plane, up to the stretch
    assert op.live.p.max_rate == (0.25, 0.25, 0.25) and op.live.p.unit == "m"


def test_tip_moves_toward_the_target_while_engaged(states, pin_arm) -> None:
    t, q = states["t"], states["q"]
    dist = {s: float(np.linalg.norm(_tip(pin_arm, q[int(round(s / DT))]) - GOAL))
            for s in (0.1, 0.3, 0.5, 0.7, 0.9)}
    assert dist[0.1] > 0.11  # it starts 12 cm away
    assert dist[0.1] > dist[0.3] > dist[0.5] > dist[0.7] > dist[0.9]
    assert dist[0.9] < 0.6 * dist[0.1]
    box_lo, box_hi = np.array([-0.831, -0.838, 0.0]), np.array([0.847, 0.837, 1.182])
    tips = np.array([_tip(pin_arm, qk) for qk in q[::50]])
    assert np.all(tips >= box_lo) and np.all(tips <= box_hi)
    assert len(t) == int(round(DURATION / DT))


def test_tau_op_is_j_transpose_of_the_bounded_spring_damper(states, pin_arm) -> None:
    """At 0.55 s the target has reached GOAL (0.1 m at 0.25 m/s from 0.1 s) and the
    hand's weight is 1: tau_op = J^T sat(K (x_d - x) - D J qd), from Pinocchio here."""
    m, d, frame = pin_arm
    for s in (0.55, 0.6, 0.7):
        k = int(round(s / DT))
        q, qd = states["q"][k], states["qd"][k]
        pin.computeJointJacobians(m, d, q)
        pin.framesForwardKinematics(m, d, q)
        jac = pin.getFrameJacobian(m, d, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
        f = K * (np.array(GOAL) - d.oMf[frame].translation) - D * jac @ qd
        if np.linalg.norm(f) > F_MAX:
            f *= F_MAX / np.linalg.norm(f)
        assert states["tau_ext"][k] == pytest.approx(jac.T @ f, abs=1e-9)


def test_stale_input_and_released_clutch_give_zero(states) -> None:
    t, tau = states["t"], np.linalg.norm(states["tau_ext"], axis=1)
    last = 0.6  # the keep-alives stop here (the out-of-workspace ones are rejected)
    assert tau[(t > 0.2) & (t < last + TIMEOUT_S)].min() > 0.05
    # zero from timeout + ramp after the last input (one tick of rounding at the edge)
    assert np.all(tau[(t >= last + TIMEOUT_S + RAMP_S + DT) & (t < 1.0)] == 0.0)
    half = int(round((last + TIMEOUT_S + RAMP_S / 2) / DT))  # half way down the ramp
    assert 0.0 < tau[half] < tau[int(round((last + TIMEOUT_S) / DT))]
    assert tau[(t > 1.05) & (t < 1.1)].min() > 0.0  # engaged again from 1.0 s
    assert np.all(tau[t >= 1.1] == 0.0)  # released at 1.1 s


def test_out_of_workspace_targets_are_rejected_and_counted(panda_live: Path) -> None:
    inputs = _topic(panda_live / "master.mcap", "/operator/input")
    assert len(inputs) == len(SCRIPT) - len(OUTSIDE)
    assert all(m["target"] in (START, GOAL) for m in inputs)
    final = _topic(panda_live / "master.mcap", "/operator/status")[-1]
    assert final["rejected"]["out_of_range"] == len(OUTSIDE)
    assert final["accepted"] == len(SCRIPT) - len(OUTSIDE)
    from common.review.report import review

    m = review(panda_live, cache=False)["operator"]  # and the review says so
    assert m["rejected"]["out_of_range"] == len(OUTSIDE)
    assert m["inputs"] == {"script": len(SCRIPT) - len(OUTSIDE)}


def test_replay_of_the_panda_run_gives_the_same_tau_op_at_every_tick(
        panda_live: Path, states, tmp_path: Path) -> None:
    sc = load_scenario("panda-live", [f"duration_s={DURATION}",
                                      f'operator={{kind = "recorded", path = '
                                      f'"{panda_live / "master.mcap"}"}}'])
    run_lockstep(sc, "proposed", tmp_path / "run")
    b = _topic(tmp_path / "run" / "master.mcap", "/master/state")
    tau_b = np.array([m["tau_ext"] for m in b])
    assert np.abs(states["tau_ext"]).max() > 1.0  # the person did something
    assert np.array_equal(states["tau_ext"], tau_b)
    assert np.array_equal(states["q"], np.array([m["q"] for m in b]))


def test_mailbox_checks_tip_targets_against_the_box() -> None:
    params = LiveHandParams(max_rate=(0.25,) * 3, q_min=(-0.5, -0.5, 0.0),
                            q_max=(0.5, 0.5, 1.0), unit="m")
    box = InputMailbox(params, 3, 250.0)
    assert box.submit('{"target": [0.3, 0.1, 0.5], "clutch": true}', "web", 0)
    cases = {'{"target": [0.3, 0.1, -0.01]}': "out_of_range",
             '{"target": [0.6, 0.1, 0.5]}': "out_of_range",
             '{"velocity": [0.0, 0.3, 0.0]}': "out_of_range",  # 0.3 m/s > 0.25
             '{"target": [0.3, NaN, 0.5]}': "non_finite",
             '{"target": [0.3, 0.1]}': "malformed"}  # joint-space length
    for i, (payload, reason) in enumerate(cases.items()):
        before = box.counts()["rejected"][reason]
        assert not box.submit(payload, "web", (i + 1) * 10_000_000)
        assert box.counts()["rejected"][reason] == before + 1
        if "velocity" in payload:  # the message gives the limit in the box's units
            assert "+-0.25 m/s" in box.counts()["last_error"]


class _Line:
    """A 'tip' that is the first three joint angles (J = [I 0]): the hand's law
    is then checkable by hand."""

    n = 4

    def tip_position(self, q: list[float]) -> tuple[float, float, float]:
        return (q[0], q[1], q[2])

    def tip_jacobian(self, q: list[float]) -> list[list[float]]:
        return [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0]]


def test_task_space_hand_velocity_moves_the_target_at_the_commanded_speed() -> None:
    hand = LiveHand(TaskSpaceHand(_Line(), 100.0, 10.0, 5.0),
                    LiveHandParams(timeout_s=10.0, ramp_s=0.0, max_rate=(0.25,) * 3,
                                   q_min=(-1.0,) * 3, q_max=(1.0,) * 3, unit="m"))
    q, qd = [0.1, 0.2, 0.3, 0.0], [0.0, 0.0, 0.1, 0.0]
    hand.step(0.0, q, qd)
    hand.offer(OperatorInput(0.0, None, [0.2, 0.0, -0.1], True))
    for k in range(1, 101):
        tau = hand.step(k * DT, q, qd)
    assert hand.target == pytest.approx([0.1 + 0.02, 0.2, 0.3 - 0.01], abs=1e-9)
    f = [100 * 0.02, 0.0, 100 * -0.01 - 10 * 0.1]  # |f| = 2.24 N < f_max
    assert tau == pytest.approx([*f, 0.0], abs=1e-9)
    hand.offer(OperatorInput(0.1, [1.0, -1.0, 1.0], None, True))  # far: F saturates
    for k in range(101, 3000):
        tau = hand.step(k * DT, q, qd)
    assert math.hypot(*tau[:3]) == pytest.approx(5.0)


def test_twist_and_gamepad_map_to_tip_velocities() -> None:
    twist = {"linear": {"x": 0.1, "y": -0.05, "z": 0.2}, "angular": {"z": 0.7}}
    assert twist_to_velocity(twist, 1.0, 3, task_space=True) == [0.1, -0.05, 0.2]
    assert twist_to_velocity(twist, 1.0, 2) == [0.7, 0.1]  # joint space unchanged
    assert twist_to_velocity({"linear": {"y": "fast"}}, 1.0, 3, task_space=True) is None
    axes = [0.5, -1.0, 0.0, 0.0, 0.05, 0.0]  # left stick right half, up full; right idle
    sp = gamepad_setpoint(axes, [1], (0.25,) * 3, TASK_AXES, TASK_SIGNS)
    assert sp == {"velocity": [0.125, 0.25, 0.0], "clutch": True}


def test_feedback_shows_the_tip_and_the_box() -> None:
    from common.realtime.operator_sources.feedback import OperatorFeedback

    sc = load_scenario("panda-live")
    op = LiveOperator(LiveConfig())
    op.attach_arm(sc.arm_model)
    q0 = list(sc.q0["master"])
    op.torque(0.0, q0, [0.0] * 7)
    fb = OperatorFeedback(op)
    fb.offer(0.0, q0, [0.0] * 7, [0.0] * 7, None, float("nan"), "normal")
    view = fb.view()
    assert view["space"] == "task" and view["box"][0][2] == 0.0
    assert view["tip"] == pytest.approx(list(sc.arm_model.tip_position(q0)))
    assert view["target"] == pytest.approx(view["tip"])  # released: resting on the handle
    # the page's drawing: base, the 7 joint origins, the tip (the slave: none received)
    chain = view["frames_master"]
    assert len(chain) == 9 and chain[0] == [0.0, 0.0, 0.0] and view["frames_slave"] is None
    assert chain[-1] == pytest.approx(view["tip"], abs=1e-4)
    # each link's length is the distance of its joint origins at any q (rigid links)
    q1 = [v + 0.3 for v in q0]
    fb.offer(0.1, q0, [0.0] * 7, [0.0] * 7, q1, 0.1, "normal")
    other = fb.view()["frames_slave"]
    assert other[-1] == pytest.approx(list(sc.arm_model.tip_position(q1)), abs=1e-4)
    for a, b, c, d in zip(chain, chain[1:], other, other[1:], strict=False):
        assert math.dist(a, b) == pytest.approx(math.dist(c, d), abs=3e-4)


@pytest.mark.parametrize(("override", "needle"), [
    ('operator.space="cartesian"', "space must be one of"),
    ("operator.x_min=[0.0, 0.0, 0.0]", "x_min and x_max come together"),
    ("operator.max_speed=0.0", "max_speed must be in (0, 5]"),
    ("operator.script=[[0.1, 0.5, 0.0, 1]]", "script rows"),
])
def test_task_space_key_errors_name_the_key(override: str, needle: str) -> None:
    with pytest.raises(ScenarioError, match=None) as exc:
        load_scenario("panda-live", [override])
    assert needle in str(exc.value) and "\n" not in str(exc.value)


# --- real time: teleop up with the Panda and a Foxglove-protocol client ----------------

RT_DURATION_S = 5.0
RT_GOAL = [0.525, 0.03, 0.56]  # 5 cm out, 3 cm aside, 3 cm down from the tip at q0
RT_PUBLISH_S = 2.0


@pytest.mark.net
def test_teleop_up_panda_follows_a_foxglove_client_in_task_space(tmp_path: Path,
                                                                 pin_arm) -> None:
    """``teleop up --scenario panda-live --operator-web``: a Foxglove-protocol client on
    the operator port advertises ``/operator/setpoint`` and publishes a tip target (and
    one NaN and one out-of-box target); the master's tip goes to it, and when the client
    stops the hand lets go within timeout + ramp (all from the master's log)."""
    import os
    import subprocess
    import sys
    import threading
    import time

    from conftest import kill_process_groups

    from common.bench.foxglove_client import ClientPublisher, collect
    from common.net.zenoh_io import free_port
    from common.realtime.operator_sources.web import FEEDBACK_TOPIC

    root = Path(__file__).resolve().parents[1]
    port = free_port()
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "common.cli", "up", "--scenario", "panda-live",
           "--duration", str(RT_DURATION_S), "--out", str(out), "--quiet",
           "--operator-web", str(port), "--start-delay", "4"]
    proc = subprocess.Popen(cmd, env=dict(os.environ, PYTHONPATH=str(root)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=tmp_path, start_new_session=True)
    url = f"ws://127.0.0.1:{port}/"
    lines: list[str] = []
    running = threading.Event()

    def read_stderr() -> None:  # the master says when its loop runs (no polling of it)
        for line in proc.stderr:
            lines.append(line)
            if line.startswith("[master] running"):
                running.set()

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    try:
        if not running.wait(60):
            proc.wait(5)
            err = "".join(lines)[-2000:]
            if "longer than --start-delay" in err:  # the machine, not the code
                pytest.skip(f"teleop up could not start in time on this machine "
                            f"(load {os.getloadavg()[0]:.1f})")
            pytest.fail("the master never ran: " + err)
        time.sleep(0.3)
        views: list = []
        for _ in range(3):  # what the page is told (the server may be slow to answer)
            views = collect(url, {FEEDBACK_TOPIC}, want=1, timeout=5)["messages"][
                FEEDBACK_TOPIC]
            if views or proc.poll() is not None:
                break
        assert views, f"no feedback from the operator server (load {os.getloadavg()[0]:.1f})"
        view = views[0][1]
        assert view["space"] == "task" and len(view["tip"]) == 3 and len(view["box"]) == 2
        if view["t"] > RT_DURATION_S - RT_PUBLISH_S - 1.0:
            pytest.skip(f"the run was seen only at t = {view['t']:.1f} s "
                        f"(load {os.getloadavg()[0]:.1f})")
        client = ClientPublisher(url)
        ch = client.advertise("/operator/setpoint", "teleop.Setpoint")
        time.sleep(0.1)
        client.publish(ch, b'{"target": [0.5, NaN, 0.5], "clutch": true}')
        client.publish(ch, b'{"target": [0.5, 0.0, -0.3], "clutch": true}')
        t_end = time.monotonic() + RT_PUBLISH_S
        while time.monotonic() < t_end:
            client.publish(ch, json.dumps({"target": RT_GOAL, "clutch": True}).encode())
            time.sleep(0.02)
        client.close()
        proc.wait(120)
        reader.join(10)
    finally:
        kill_process_groups(proc)
    assert proc.returncode == 0, "".join(lines)[-3000:]
    log = out / "master.mcap"
    with log.open("rb") as f:
        missed = np.mean([json.loads(m.data)["missed"] for _s, _c, m in
                          make_reader(f).iter_messages(topics=["/master/loop"])])
    inputs = _topic(log, "/operator/input")
    assert inputs and all(m["target"] == RT_GOAL and m["source"] == "foxglove"
                          for m in inputs)
    gaps = np.diff([m["t"] for m in inputs])
    if gaps.max() > TIMEOUT_S:  # the hand let go while the client was publishing
        pytest.skip(f"inputs {gaps.max() * 1e3:.0f} ms apart while the client published "
                    f"every 20 ms (the master missed {missed:.1%} of its ticks, load "
                    f"{os.getloadavg()[0]:.1f}): the machine disturbed the run")
    why = f"(the master missed {missed:.1%} of its ticks, load {os.getloadavg()[0]:.1f})"
    final = _topic(log, "/operator/status")[-1]
    assert final["rejected"]["non_finite"] == 1, (final, why)
    assert final["rejected"]["out_of_range"] == 1, (final, why)
    state = _topic(log, "/master/state")
    t = np.array([m["t"] for m in state])
    dist = np.array([np.linalg.norm(_tip(pin_arm, np.array(m["q"])) - RT_GOAL)
                     for m in state])
    t_first = inputs[0]["t"]
    # the let-go counts from the newest input's arrival on the run's clock (a loop behind
    # it, catching up, applies it at an earlier tick time)
    t_last = max(inputs[-1]["t"], inputs[-1]["t_in"])
    d0 = dist[np.searchsorted(t, t_first)]
    assert d0 > 0.06, why  # 6.7 cm away at the start
    d_end = dist[np.searchsorted(t, t_last)]
    assert d_end < 0.2 * d0, (d0, d_end, why)  # the tip went to the target
    tau = np.linalg.norm([m["tau_ext"] for m in state], axis=1)
    pulled = tau[(t > t_first + 0.05) & (t < t_first + 0.3)].max()
    assert pulled > 0.5, (pulled, why)  # the hand pulled
    after = t >= t_last + TIMEOUT_S + RAMP_S + DT
    assert np.all(tau[after] == 0.0), (t[after][tau[after] != 0.0][:3], t_last, why)


def test_page_shows_tip_sliders_and_sends_a_tip_target() -> None:
    """The operator page on a 3-D arm, in a real headless Chromium (no run: the feedback
    is offered by hand): x, y, z sliders with the workspace box as their ranges, starting
    at the tip; the clutch and a slider send a 3-coordinate target to the mailbox."""
    import time

    from cdp_browser import Browser, chromium_path

    from common.realtime.operator_sources.feedback import OperatorFeedback
    from common.realtime.operator_sources.web import WebSource

    if chromium_path() is None:
        pytest.skip("no chromium (apt-get install chromium)")
    sc = load_scenario("panda-live")
    op = LiveOperator(LiveConfig())
    op.attach_arm(sc.arm_model)
    q0 = list(sc.q0["master"])
    op.torque(0.0, q0, [0.0] * 7)  # the hand rests on the tip
    feedback = OperatorFeedback(op)
    rendered = [0.1 * j - 0.25 for j in range(7)]  # what the hand feels [N m]
    feedback.offer(0.5, q0, rendered, [0.0] * 7, q0, 0.1034, "safe")
    web = WebSource(op, feedback, port=0)
    browser = Browser("about:blank")
    try:
        browser.navigate(web.url)
        browser.wait_for("document.getElementById('tip').textContent !== '-'", timeout=30)
        shown = browser.evaluate(
            "[document.getElementById('task').hidden, document.getElementById('arms').hidden,"
            " ...['tx', 'ty', 'tz'].map(i => document.getElementById(i)).map(s => "
            "[parseFloat(s.min), parseFloat(s.max), parseFloat(s.value)])]")
        assert shown[0] is False and shown[1] is False  # sliders and the two projections
        # what the master feels, on a 3-D arm too: the rendered torque of each joint, the
        # measured one-way delay and the safety state (flagged when not normal)
        values = browser.evaluate("['force', 'delay', 'safety'].map(i => "
                                  "document.getElementById(i).textContent)")
        assert [float(x) for x in values[0].split(",")] == pytest.approx(rendered, abs=5e-4)
        assert values[1:] == ["103.4", "safe"]
        assert browser.evaluate("document.getElementById('safety').className") == "bad"
        tip = sc.arm_model.tip_position(q0)
        for i, (lo, hi, value) in enumerate(shown[2:]):
            assert (lo, hi) == (op.live.p.q_min[i], op.live.p.q_max[i])
            assert value == pytest.approx(tip[i], abs=0.005)  # a slider step
        browser.evaluate("document.getElementById('clutch').click()")
        browser.evaluate("(() => { const s = document.getElementById('tz'); s.value = 0.5; "
                         "s.dispatchEvent(new Event('input')); return 1; })()")
        deadline = time.monotonic() + 10
        item = None
        while time.monotonic() < deadline:
            got = op.mailbox.take()
            if got is not None and got[2][0] is not None and abs(got[2][0][2] - 0.5) < 1e-3:
                item = got
                break
            time.sleep(0.02)
        assert item is not None, op.mailbox.counts()
        _arrival, source, (target, _velocity, clutch) = item
        assert source == "web" and clutch is True and len(target) == 3
        assert target[0] == pytest.approx(tip[0], abs=0.005)
        # the drawing: the master's tip is drawn (blue) where the side view projects it,
        # and a drag there to a point 10 cm out and 5 cm aside asks for that x and y
        # (z kept): the drag target
        want = [tip[0] + 0.1, tip[1] - 0.05, 0.5]
        got_px = browser.evaluate(f"""(() => {{
            const [x, y] = pane(1).to({list(tip)});
            const px = ctx.getImageData(Math.round(x), Math.round(y), 1, 1).data;
            const [dx, dy] = pane(0).to({want}), r = canvas.getBoundingClientRect();
            const at = {{clientX: r.left + dx, clientY: r.top + dy, bubbles: true}};
            canvas.dispatchEvent(new PointerEvent('pointerdown', at));
            window.dispatchEvent(new PointerEvent('pointerup', at));
            return [px[0], px[1], px[2], px[3]]; }})()""")
        assert got_px[3] > 0 and got_px[2] > 150 and got_px[0] < 100, got_px  # blue #26c
        deadline = time.monotonic() + 10
        item = None
        while time.monotonic() < deadline:
            got = op.mailbox.take()
            if got is not None and abs(got[2][0][0] - want[0]) < 0.006:
                item = got
                break
            time.sleep(0.02)
        assert item is not None, op.mailbox.counts()
        assert item[2][0] == pytest.approx(want, abs=0.006)  # a slider step of 5 mm
    finally:
        browser.close()
        web.close()


def test_tip_script_rows_on_the_planar_arm_are_a_one_line_error() -> None:
    """Rows [t, x, y, z, clutch] on the planar arm's joint-space hand (space "auto") would
    be read as joint targets: refused when the scenario loads."""
    with pytest.raises(ScenarioError) as exc:
        load_scenario("paper-sim", ['operator={kind = "live", script = '
                                    '[[0.1, 0.3, 0.1, 0.0, 1]]}'])
    assert "joint-space hand" in str(exc.value) and "\n" not in str(exc.value)
    # the same rows with space = "task" are the planar arm's tip (its horizontal plane)
    sc = load_scenario("paper-sim", ['operator={kind = "live", space = "task", x_min = '
                                     '[-1.0, -1.0, -0.1], x_max = [1.0, 1.0, 0.1], script = '
                                     '[[0.1, 0.3, 0.1, 0.0, 1]]}'])
    assert sc.operator["space"] == "task"
