"""The scheme layer's shared pieces: gain validation, the classic schemes' tick contract,
the energy limiter, the registry and the paper/ideal declarations.

Pure: each test builds a scheme side or a limiter and checks a property stated in
``common/control/schemes/base.py`` (what is sent at the first tick, the record's fields,
the limiter's passivity bound E_out <= E_received) on small numbers.
"""

from __future__ import annotations

import math

import pytest

from common.control.node import NodeConfig, PeerSample
from common.control.params import ControlParams
from common.control.schemes import DEFAULT_SCHEME, SCHEMES, make_scheme, scheme_class, scheme_config
from common.control.schemes.base import ClassicScheme, EnergyLimiter, Scheme, per_joint
from common.control.schemes.paper import V1_FIELDS, IdealScheme, PaperScheme
from common.control.schemes.pd import PdConfig, PdScheme


def node_cfg(role: str = "master", **kw: object) -> NodeConfig:
    opts: dict = {"role": role, "params": ControlParams(), "predictor": "proposed",
                  "q0": (0.1, -0.2), "peer_q0": (0.3, 0.4), "theta_hat0": (0.08, 0.01, 0.01),
                  "nominal_peer_delay_steps": 40, **kw}
    return NodeConfig(**opts)


def test_per_joint_converts_and_checks_length_and_sign() -> None:
    assert per_joint("kp", [1, 2.5]) == (1.0, 2.5)
    assert per_joint("kp", (3.0,), n=1) == (3.0,)
    with pytest.raises(ValueError) as err:
        per_joint("kp", (1.0, 2.0), n=3)
    assert str(err.value) == "kp must have 3 entries, got [1.0, 2.0]"
    with pytest.raises(ValueError) as err:
        per_joint("kd", (1.0, "x"))  # type: ignore[arg-type]
    assert str(err.value) == "kd must be a list of numbers, got (1.0, 'x')"
    with pytest.raises(ValueError) as err:
        per_joint("kd", (1.0, None))  # type: ignore[arg-type]
    assert str(err.value).startswith("kd must be a list of numbers, got")
    with pytest.raises(ValueError) as err:
        per_joint("b", 2.0)  # type: ignore[arg-type]
    assert str(err.value) == "b must be a list of numbers, one per joint, got 2.0"
    with pytest.raises(ValueError) as err:
        per_joint("b", (1.0, 0.0))
    assert str(err.value) == "b entries must be finite and > 0, got [1.0, 0.0]"
    with pytest.raises(ValueError) as err:
        per_joint("b", (-1.0, 1.0), allow_zero=True)
    assert str(err.value) == "b entries must be finite and >= 0, got [-1.0, 1.0]"
    assert per_joint("b", (0.0, 1.0), allow_zero=True) == (0.0, 1.0)
    # positive=False: signed entries, still finite
    assert per_joint("offset", (-1.0, 0.0), positive=False) == (-1.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        per_joint("offset", (float("nan"),), positive=False)


def test_energy_limiter_lets_out_only_what_was_reported() -> None:
    lim = EnergyLimiter(2)
    assert lim.available(0) == 0.0 and lim.clipped == 0
    lim.observe([1.0, 0.5])
    lim.observe([0.8, 0.7])  # cumulative: an older report never lowers it
    assert lim.e_recv == [1.0, 0.7]
    lim.spend(0, 0.25)
    assert lim.available(0) == 0.75 and lim.available(1) == 0.7
    lim.spend(1, 1.0)  # overspent (the caller cuts first): nothing, not a negative amount
    assert lim.available(1) == 0.0
    assert lim.e_out == [0.25, 1.0]


def test_classic_scheme_first_sample_record_and_hold_tick() -> None:
    s = PdScheme(PdConfig(), node_cfg("slave"))
    assert isinstance(s, ClassicScheme) and isinstance(s, Scheme)
    assert (s.role, s.n, s.dt, s.k, s.guard) == ("slave", 2, ControlParams().dt, 0, None)
    out = s.begin_tick([0.5, -0.5])
    assert out.k == 0 and out.peer_delay_steps == -1 and out.tau == [0.5, -0.5]
    assert all(math.isnan(v) for v in out.r + out.q_d + out.qd_d)
    assert out.x == s.payload and out.x is not s.payload  # a copy: later ticks don't alter it
    peer = PeerSample(12, [0.0, 0.0], [0.0, 0.0], 6, -1, x={"q": [0.0, 0.0], "qd": [0.0, 0.0]})
    rec = s.hold_tick([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], peer)  # safe mode: the law runs on
    assert (rec.k, rec.n, rec.sample_k, rec.n_replica) == (0, 6, 12, -1)
    assert len(rec.theta_hat) == ControlParams().n_params
    assert all(math.isnan(v) for v in rec.theta_hat + rec.r + rec.rhat + rec.replica
               + rec.qdd_d)
    assert s.begin_tick([0.0, 0.0]).peer_delay_steps == 6  # the delay of its last sample
    assert s.begin_tick([0.0, 0.0]).k == 1
    # a sample without a payload (a paper message) counts as none
    rec = s.finish_tick([0.0, 0.0], [0.0, 0.0], [0.0, 0.0],
                        PeerSample(13, [0.0, 0.0], [0.0, 0.0], 2, -1))
    assert (rec.n, rec.sample_k) == (-1, -1) and s.begin_tick([0.0]).peer_delay_steps == -1


def test_registry_builds_each_kind_and_names_the_choices() -> None:
    assert DEFAULT_SCHEME == "paper"
    assert set(SCHEMES) == {"paper", "ideal", "wave", "tdpa", "pd"}
    assert isinstance(scheme_config({}), PaperScheme.config_cls)  # no kind: the paper's
    for kind in ("paper", "ideal", "wave", "tdpa", "pd"):
        cls = scheme_class(kind)
        assert cls.kind == kind
        assert isinstance(scheme_config({"kind": kind}), cls.config_cls)
    pd = make_scheme({"kind": "pd", "kp": [1.0, 2.0]}, node_cfg())
    assert isinstance(pd, PdScheme) and pd.c.kp == (1.0, 2.0)
    assert scheme_config({"kind": "pd", "kv": [0.0, 0.0]}).kv == (0.0, 0.0)
    with pytest.raises(ValueError) as err:
        scheme_class("nope")
    assert str(err.value).startswith("[scheme] kind 'nope' unknown") and "'pd'" in str(err.value)


def test_paper_and_ideal_declare_the_v1_message() -> None:
    assert V1_FIELDS == ("r", "q_d", "qd_d", "tau", "q", "qd")
    assert PaperScheme.wire_version == 1 and IdealScheme.wire_version == 1
    assert PaperScheme.sends == {"master": V1_FIELDS, "slave": V1_FIELDS}
    assert PaperScheme.review_features == frozenset({"prediction", "generator", "replica"})
    assert not PaperScheme.zero_delay_link and IdealScheme.zero_delay_link
    assert issubclass(PaperScheme, Scheme)  # registered as a scheme
    assert PaperScheme.diagnostic_names("master", 7) == ()
    paper = make_scheme({"kind": "paper"}, node_cfg())
    assert paper.diagnostic_values() == [] and paper.cfg.predictor == "proposed"
    assert paper.cfg.nominal_peer_delay_steps == 40
    ideal = make_scheme({"kind": "ideal"}, node_cfg())
    # zero delay: the newest value, no predictor, no nominal delay
    assert ideal.cfg.predictor == "none" and ideal.cfg.nominal_peer_delay_steps == 0
    assert ideal.cfg.q0 == (0.1, -0.2)
    assert PdScheme.wire_version == 2 and not PdScheme.zero_delay_link


class Minimal(Scheme):
    """A new scheme as a user writes it: only the two tick methods."""

    kind = "minimal"

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def begin_tick(self, tau_ext: list[float]) -> object:  # type: ignore[override]
        return tau_ext

    def finish_tick(self, q, qd, tau_ext, peer, n_replica=None):  # type: ignore[no-untyped-def]
        self.calls.append((q, qd, tau_ext, peer, n_replica))
        return "record"


def test_a_new_scheme_inherits_empty_declarations_and_the_hold_tick() -> None:
    from common.control.schemes.base import SchemeConfig
    assert Minimal.config_cls is SchemeConfig and Minimal.wire_version == 2
    assert Minimal.sends == {"master": (), "slave": ()}
    assert Minimal.diagnostics == {"master": (), "slave": ()}
    assert Minimal.review_features == frozenset() and Minimal.zero_delay_link is False
    assert Minimal.diagnostic_names("slave", 3) == ()
    s = Minimal()
    assert s.diagnostic_values() == []
    # safe mode runs the scheme's own law, with every argument passed on
    assert s.hold_tick([1.0], [2.0], [3.0], None, 7) == "record"
    assert s.calls == [([1.0], [2.0], [3.0], None, 7)]


def test_paper_scheme_keeps_its_config() -> None:
    config = scheme_config({"kind": "paper"})
    paper = PaperScheme(config, node_cfg())
    assert paper.config is config
    ideal = IdealScheme(scheme_config({"kind": "ideal"}), node_cfg())
    assert ideal.config == scheme_config({"kind": "ideal"})


def test_classic_base_keeps_the_configs_and_starts_with_an_empty_payload() -> None:
    class Bare(ClassicScheme):
        kind = "bare"

        def finish_tick(self, q, qd, tau_ext, peer, n_replica=None):  # type: ignore[no-untyped-def]
            return self._record(q, qd, tau_ext, [0.0] * self.n, -1, -1)

    cfg = node_cfg()
    config = PdConfig()
    s = Bare(config, cfg)
    assert s.config is config and s.cfg is cfg
    assert s.begin_tick([0.0, 0.0]).x == {}


def test_gravity_of_the_wrong_length_is_an_error() -> None:
    class Gravity:
        def gravity(self, q: list[float]) -> list[float]:
            return [0.0, 0.0, 0.0]

    s = PdScheme(PdConfig(), node_cfg(arm_model=Gravity()))
    with pytest.raises(ValueError):
        s.finish_tick([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], None)
