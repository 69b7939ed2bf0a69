"""The relay's loss models draw by draw, against chains written out here.

``netem/loss.py``'s models are driven with scripted uniform draws (values chosen at the
thresholds, where ``<`` and ``<=`` differ), and each verdict is compared with the model
as the literature states it, reimplemented in the test: Bernoulli loss; the
Gilbert-Elliott chain (loss drawn in the current state with 1 - k / 1 - h, then the move,
E. N. Gilbert 1960, E. O. Elliott 1963); the 4-state GI chain of Salsano et al. (2010),
one transition per packet, lost in states 3 and 4. The long-run loss rates are checked
against the Cesaro average of the state occupation computed from the transition matrix,
which also covers the chains with absorbing states.
"""

from __future__ import annotations

import numpy as np
import pytest

from netem import ConfigError
from netem.loss import (
    LOSS_MODELS,
    FourStateConfig,
    FourStateLoss,
    GilbertElliottConfig,
    GilbertElliottLoss,
    LossConfig,
    LossModel,
    NoLoss,
    NoLossConfig,
    RandomLoss,
    RandomLossConfig,
    loss_config_from_dict,
    loss_config_to_dict,
    make_loss_model,
    register_loss_model,
)


class Draws:
    """A scripted uniform stream: ``next()`` returns the given values in order."""

    def __init__(self, values: list[float]) -> None:
        self.values = list(values)

    def next(self) -> float:
        return self.values.pop(0)


def cesaro(P: np.ndarray, doublings: int = 16) -> np.ndarray:
    """The Cesaro mean (1/N) sum_{n=1..N} P^n, N = 2^doublings: row i is the long-run
    state occupation from state i, whether or not the chain has absorbing states or a
    period. Built by doubling: S_2m = S_m + P^m S_m."""
    S, Pm = P.copy(), P.copy()
    for _ in range(doublings):
        S = S + Pm @ S
        Pm = Pm @ Pm
    return S / 2**doublings


# -- random -------------------------------------------------------------------------------

def test_random_loss_is_u_below_p() -> None:
    model = RandomLoss(RandomLossConfig(p=0.25), Draws([0.0, 0.2499, 0.25, 0.9]))
    assert [model.lost() for _ in range(4)] == [True, True, False, False]
    assert model.stationary_loss() == 0.25
    assert RandomLossConfig().p == 0.0


def test_no_loss() -> None:
    model = make_loss_model(NoLossConfig(), Draws([]))
    assert isinstance(model, NoLoss) and not model.lost() and model.stationary_loss() == 0.0


# -- Gilbert-Elliott -----------------------------------------------------------------------

def gilbert_reference(p: float, r: float, h: float, k: float, draws: list[float]) -> list[bool]:
    """Two draws per packet: the loss in the current state, then the move."""
    out, bad = [], False
    for u_loss, u_move in zip(draws[::2], draws[1::2], strict=True):
        out.append(u_loss < (1.0 - h if bad else 1.0 - k))
        bad = not (u_move < r) if bad else u_move < p
    return out


@pytest.mark.parametrize("p, r, h, k", [(0.3, 0.6, 0.0, 1.0), (0.3, 0.6, 0.4, 0.9),
                                        (0.5, 0.5, 0.5, 0.5)])
def test_gilbert_elliott_draw_by_draw(p: float, r: float, h: float, k: float) -> None:
    # thresholds exactly, just below, and far: p, r, 1 - h, 1 - k and their neighbours
    edges = sorted({p, r, 1 - h, 1 - k, 0.0, 0.999})
    draws = [e + d for e in edges for d in (-1e-9, 0.0) if 0.0 <= e + d < 1.0]
    rng = np.random.default_rng(5)
    draws += list(rng.permutation(draws * 3))
    draws += list(rng.random(400))
    if len(draws) % 2:
        draws.append(0.5)
    model = GilbertElliottLoss(GilbertElliottConfig(p=p, r=r, h=h, k=k), Draws(draws))
    got = [model.lost() for _ in range(len(draws) // 2)]
    assert got == gilbert_reference(p, r, h, k, draws)


def test_gilbert_elliott_starts_good_and_moves_after_the_packet() -> None:
    model = GilbertElliottLoss(GilbertElliottConfig(p=0.5, r=0.5), Draws(
        [0.99, 0.1,    # good: kept (1 - k = 0); then good -> bad (0.1 < p)
         0.99, 0.7,    # bad: lost (h = 0); stays bad (0.7 >= r)
         0.99, 0.5,    # bad: lost; 0.5 >= r: stays bad
         0.99, 0.49,   # bad: lost; 0.49 < r: back to good
         0.0, 0.5]))   # good: kept; 0.5 is not < p: stays good
    assert model.bad is False
    assert [model.lost() for _ in range(5)] == [False, True, True, True, False]
    assert model.bad is False


def gilbert_matrix(p: float, r: float) -> np.ndarray:
    return np.array([[1.0 - p, p], [r, 1.0 - r]])


@pytest.mark.parametrize("p, r, h, k", [(0.1, 0.3, 0.0, 1.0), (0.05, 0.3, 0.4, 0.98),
                                        (0.0, 0.0, 0.2, 0.7), (0.0, 0.4, 0.2, 0.7),
                                        (0.3, 0.0, 0.2, 0.7), (1.0, 1.0, 0.1, 0.9)])
def test_gilbert_elliott_long_run_loss(p: float, r: float, h: float, k: float) -> None:
    model = GilbertElliottLoss(GilbertElliottConfig(p=p, r=r, h=h, k=k), Draws([]))
    # the loss of a packet is drawn in its state: (1 - k, 1 - h), weighted by the long-run
    # occupation from the good state
    occupation = cesaro(gilbert_matrix(p, r))[0]
    expected = occupation @ np.array([1.0 - k, 1.0 - h])
    assert model.stationary_loss() == pytest.approx(expected, abs=1e-3)


def test_gilbert_elliott_defaults() -> None:
    cfg = GilbertElliottConfig(p=0.2)
    assert (cfg.r, cfg.h, cfg.k) == (0.8, 0.0, 1.0)
    assert GilbertElliottConfig().p == 0.0 and GilbertElliottConfig().r == 1.0
    assert GilbertElliottConfig(p=0.2, r=0.1).r == 0.1


# -- 4-state ----------------------------------------------------------------------------

def four_state_reference(c: FourStateConfig, draws: list[float]) -> list[bool]:
    """One transition per packet from the cumulative row of the current state (state 4
    always goes back to 1); lost if the new state is 3 or 4."""
    P = c.transition_matrix()
    s, out = 0, []
    for u in draws:
        row = P[s]
        if s == 3:
            s = 0
        else:
            # the order of the kernel's comparisons: 1 -> 3 then 1 -> 4; 3 -> 1 then 3 -> 2
            order = {0: [2, 3], 1: [2], 2: [0, 1]}[s]
            edge = 0.0
            for j in order:
                edge += row[j]
                if u < edge:
                    s = j
                    break
        out.append(s >= 2)
    return out


@pytest.mark.parametrize("cfg", [
    dict(p13=0.2, p31=0.5, p32=0.3, p23=0.6, p14=0.1),
    dict(p13=0.5, p31=0.25, p32=0.25, p23=0.5, p14=0.5),
    dict(p13=0.1),
])
def test_four_state_draw_by_draw(cfg: dict[str, float]) -> None:
    c = FourStateConfig(**cfg)
    edges = {c.p13, c.p13 + c.p14, c.p23, c.p31, c.p31 + c.p32}
    draws = [e + d for e in sorted(edges) for d in (-1e-9, 0.0) if 0.0 <= e + d < 1.0]
    rng = np.random.default_rng(3)
    draws = list(rng.permutation(draws * 20)) + list(rng.random(500))
    model = FourStateLoss(c, Draws(draws))
    got = [model.lost() for _ in draws]
    assert got == four_state_reference(c, draws)


def test_four_state_walks_every_state() -> None:
    c = FourStateConfig(p13=0.3, p31=0.4, p32=0.4, p23=0.5, p14=0.2)
    draws = [0.3,   # 1: not < p13 = 0.3, < p13 + p14 = 0.5: to 4 (lost)
             0.0,   # 4: always back to 1
             0.5,   # 1: not < 0.5: stays
             0.49,  # 1: to 4
             0.79,  # 4: to 1
             0.1,   # 1: to 3 (lost)
             0.79,  # 3: not < p31 = 0.4, < p31 + p32 = 0.8: to 2 (received)
             0.5,   # 2: not < p23 = 0.5: stays
             0.49,  # 2: to 3
             0.8,   # 3: not < 0.8: stays
             0.39]  # 3: to 1
    model = FourStateLoss(c, Draws(draws))
    states, lost = [], []
    for _ in draws:
        lost.append(model.lost())
        states.append(model.state)
    assert states == [4, 1, 1, 4, 1, 3, 2, 2, 3, 3, 1]
    assert lost == [s in (3, 4) for s in states]


@pytest.mark.parametrize("cfg", [
    dict(p13=0.02, p31=0.3, p32=0.2, p23=0.4, p14=0.01),
    dict(p13=0.1),  # reduces to random loss
    dict(p13=0.0, p14=0.2),  # never leaves the gap: isolated losses only
    dict(p13=0.0, p14=0.0),
    dict(p13=0.2, p31=0.3, p32=0.4, p23=0.0),  # ends in state 2: nothing more lost
    dict(p13=0.2, p31=0.0, p32=0.0),  # trapped in state 3
    dict(p13=0.2, p31=0.0, p32=0.5, p23=0.25),  # trapped in {2, 3}
    dict(p13=0.2, p31=0.5, p32=0.0, p23=0.0),  # p23 = 0 but state 2 unreachable
    dict(p13=0.3, p31=0.6, p32=0.4, p23=1.0, p14=0.7),
    dict(p13=1.0),  # always into the burst, never out (p31 = 1 - p13 = 0)
    dict(p13=1.0, p31=0.5),  # alternates 1, 3
    dict(p13=0.2, p31=0.0, p32=0.0, p23=0.0),  # trapped in state 3, p23 irrelevant
    dict(p13=0.0, p31=0.5, p32=0.5, p23=0.0, p14=0.3),  # the burst states unreachable
])
def test_four_state_long_run_loss(cfg: dict[str, float]) -> None:
    c = FourStateConfig(**cfg)
    model = FourStateLoss(c, Draws([]))
    occupation = cesaro(c.transition_matrix())[0]  # from state 1
    assert model.stationary_loss() == pytest.approx(occupation[2] + occupation[3], abs=1e-3)


def test_four_state_defaults_and_limits() -> None:
    c = FourStateConfig(p13=0.3)
    assert (c.p31, c.p32, c.p23, c.p14) == (0.7, 0.0, 1.0, 0.0)
    assert FourStateConfig().p31 == 1.0
    FourStateConfig(p13=0.6, p14=0.4)  # leaving state 1 with probability exactly 1
    FourStateConfig(p13=0.5, p31=0.5, p32=0.5)
    # the rounding tolerance: a sum of exactly 1 + 1e-12 still leaves the state
    over = (1.0 + 1e-12) - 0.5
    assert 0.5 + over == 1.0 + 1e-12
    FourStateConfig(p13=0.5, p14=over)
    FourStateConfig(p13=0.5, p31=0.5, p32=over)
    with pytest.raises(ConfigError) as ei:
        FourStateConfig(p13=0.6, p14=0.41)
    assert str(ei.value) == "p14: p13 + p14 must be <= 1 (leaving state 1), got 0.6 + 0.41"
    with pytest.raises(ConfigError) as ei:
        FourStateConfig(p13=0.5, p31=0.5, p32=0.51)
    assert str(ei.value) == "p32: p31 + p32 must be <= 1 (leaving state 3), got 0.5 + 0.51"


@pytest.mark.parametrize("key", ["p13", "p31", "p32", "p23", "p14"])
def test_four_state_probabilities_named(key: str) -> None:
    with pytest.raises(ConfigError) as ei:
        FourStateConfig(**{"p13": 0.0, key: 1.5})
    assert ei.value.key == key
    assert str(ei.value) == (f"{key}: must be a probability in [0, 1] (a fraction, not "
                             f"percent), got 1.5")


@pytest.mark.parametrize("key", ["p", "r", "h", "k"])
def test_gilbert_elliott_probabilities_named(key: str) -> None:
    with pytest.raises(ConfigError) as ei:
        GilbertElliottConfig(**{key: -0.5})
    assert ei.value.key == key


# -- the registry and the tables ---------------------------------------------------------

def test_a_model_refuses_another_models_config() -> None:
    with pytest.raises(TypeError, match=r"^RandomLoss needs a RandomLossConfig$"):
        RandomLoss(NoLossConfig(), Draws([]))  # type: ignore[arg-type]


def test_register_refuses_a_config_of_another_name() -> None:
    class Odd(LossModel):
        name = "odd"
        config_cls = RandomLossConfig

        def lost(self) -> bool:
            return False

        def stationary_loss(self) -> float:
            return 0.0

    with pytest.raises(TypeError, match=r"^Odd: config model 'random' != 'odd'$"):
        register_loss_model(Odd)
    assert "odd" not in LOSS_MODELS


def test_register_and_make_a_new_model() -> None:
    from dataclasses import dataclass
    from typing import ClassVar

    @dataclass(frozen=True)
    class AllConfig(LossConfig):
        model: ClassVar[str] = "test-all"

    class All(LossModel):
        name = "test-all"
        config_cls = AllConfig

        def lost(self) -> bool:
            return True

        def stationary_loss(self) -> float:
            return 1.0

    try:
        assert register_loss_model(All) is All
        assert isinstance(make_loss_model(AllConfig(), Draws([])), All)
    finally:
        LOSS_MODELS.pop("test-all", None)


def test_tables_default_to_random_and_round_trip() -> None:
    cfg = loss_config_from_dict({"p": 0.3})
    assert cfg == RandomLossConfig(p=0.3)
    assert loss_config_to_dict(cfg) == {"model": "random", "p": 0.3}
    ge = loss_config_from_dict({"model": "gilbert_elliott", "p": 0.1})
    assert loss_config_to_dict(ge) == {"model": "gilbert_elliott", "p": 0.1, "r": 0.9,
                                       "h": 0.0, "k": 1.0}
    assert loss_config_from_dict(loss_config_to_dict(ge)) == ge
    assert loss_config_to_dict(NoLossConfig()) == {"model": "none"}


def test_table_errors_name_the_table() -> None:
    with pytest.raises(ConfigError) as ei:
        loss_config_from_dict({"model": "random", "p": 2.0}, where="links.up.loss")
    assert ei.value.key == "links.up.loss.p"
    with pytest.raises(ConfigError) as ei:
        loss_config_from_dict({"model": "bursty"})
    assert str(ei.value) == ("loss.model: unknown value 'bursty'; allowed values: 4state, "
                             "gilbert_elliott, none, random")
    with pytest.raises(ConfigError) as ei:
        loss_config_from_dict(0.1)
    assert str(ei.value) == "loss: must be a table (dict), got 0.1"
