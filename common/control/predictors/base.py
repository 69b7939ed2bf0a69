"""Common interface of the state predictors (Section IV) and their registry by name.

A predictor runs on one side and predicts the *other* side's generator variable
``r = qd_d + Lambda q_d`` at the current tick k from a delayed sample. Seen from the
predictor, the remote generator (13)/(14) is, per joint,

    r(k+1) = phi r(k) + (1 - phi) (u(k) + f(k) / K),

where ``u`` is the remote's own prediction of *this* side (which this side knows only
through its replica of it) and ``f`` is the remote force term (+tau_op for the master's
r_md, -tau_env for the slave's r_sd). Each tick the owner calls

    rhat = predictor.predict(r_sample, f_sample, n)   # sample taken n ticks ago
    ...
    predictor.commit(u)                               # u(k), then k -> k+1

The same classes also serve as *replicas*: a side runs the other side's predictor of
its own state from its own history, which reproduces the remote value exactly under
constant delay (DESIGN.md section 4). All arithmetic is pure (no clock, no I/O).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

from mypy_extensions import mypyc_attr

from common.control.params import ControlParams


@mypyc_attr(native_class=False)  # a plain dataclass: its checks name the key
@dataclass(frozen=True)
class PredictorConfig:
    """Options common to all predictors; subclasses add their own fields."""

    max_delay_steps: int = 4000  # longest delay the history covers (4 s at 1 kHz)


@mypyc_attr(allow_interpreted_subclasses=True)  # subclassed in plain Python
class Predictor(ABC):
    """Predicts the remote r(k) from r and f sampled n ticks ago."""

    name: ClassVar[str]
    config_cls: ClassVar[type[PredictorConfig]] = PredictorConfig

    def __init__(self, params: ControlParams, r0: list[float],
                 config: PredictorConfig | None = None) -> None:
        self.p = params
        self.cfg = config or self.config_cls()
        if self.cfg.max_delay_steps < 1:
            raise ValueError(f"max_delay_steps must be >= 1, got {self.cfg.max_delay_steps}")
        self.n_joints = params.n_joints
        self.r0 = [float(v) for v in r0]
        self.k = 0
        self.clamped = 0  # ticks whose delay exceeded the history and was clamped

    def _clamp(self, n: int) -> int:
        """Delay in ticks limited to [0, min(k, max_delay_steps)] (and counted)."""
        if 0 <= n <= self.k and n <= self.cfg.max_delay_steps:
            return n
        if n > self.cfg.max_delay_steps:
            self.clamped += 1
        return max(0, min(n, self.k, self.cfg.max_delay_steps))

    @abstractmethod
    def predict(self, r_sample: list[float], f_sample: list[float], n: int) -> list[float]:
        """Prediction of the remote r(k) from r(k-n) and f(k-n)."""

    def commit(self, u: list[float]) -> None:
        """Record u(k), the remote generator's input at tick k, and advance to k+1."""
        self.k += 1

    def tick_methods(self) -> tuple[Callable[[list[float], list[float], int], list[float]],
                                    Callable[[list[float]], None]]:
        """``(predict, commit)`` as the node binds them once; a subclass may hand out
        faster versions of the same arithmetic (the proposed predictor's two-joint ones)."""
        return self.predict, self.commit


PREDICTORS: dict[str, type[Predictor]] = {}


def register_predictor(cls: type[Predictor]) -> type[Predictor]:
    """Class decorator: make a predictor selectable by its ``name``."""
    PREDICTORS[cls.name] = cls
    return cls


def make_predictor(name: str, params: ControlParams, r0: list[float],
                   config: PredictorConfig | None = None) -> Predictor:
    """Build a registered predictor by name, with a clear error for unknown names."""
    try:
        cls = PREDICTORS[name]
    except KeyError:
        raise ValueError(
            f"unknown predictor {name!r}; choose one of: {', '.join(sorted(PREDICTORS))}"
        ) from None
    if config is not None and not isinstance(config, cls.config_cls):
        config = cls.config_cls(max_delay_steps=config.max_delay_steps)
    return cls(params, r0, config)
