"""The conventional predictor of [16][17], as reconstructed for comparison.

The paper gives only its error equation (23). That equation is matched by a model
simulator of the remote generator driven by the *delayed* force with delayed error
feedback (DESIGN.md section 4):

    d rhat/dt = -a rhat + a u + f(t - T) / Mbar - E (r(t - T) - rhat(t - T)),

with E = E_m = E_s = diag(-0.2112, -0.2773) from the paper. It is discretized with
the same zero-order hold as the generator:

    rhat(k+1) = phi rhat(k) + (1-phi) (u(k) + f(k-N)/K) - (1-phi)/a E (r(k-N) - rhat(k-N)).

Its error therefore carries past errors forward (the 2nd and 3rd terms of (23)) and
decays only asymptotically, unlike the proposed predictor's.
"""

from __future__ import annotations

from dataclasses import dataclass

from mypy_extensions import mypyc_attr

from common.control.params import ControlParams
from common.control.predictors.base import Predictor, PredictorConfig, register_predictor


@mypyc_attr(native_class=False)  # a plain dataclass: its checks name the key
@dataclass(frozen=True)
class ConventionalConfig(PredictorConfig):
    """``e_gain`` overrides the scenario's E gains when given."""

    e_gain: tuple[float, ...] | None = None


class ConventionalPredictor(Predictor):
    name = "conventional"
    config_cls = ConventionalConfig

    def __init__(self, params: ControlParams, r0: list[float],
                 config: PredictorConfig | None = None) -> None:
        super().__init__(params, r0, config)
        e_gain = getattr(self.cfg, "e_gain", None) or params.e_conv
        size = self.cfg.max_delay_steps + 1
        self._size = size
        self._phi = list(params.phi)
        self._k_gain = list(params.k)
        # ZOH weight of the error-feedback input: (1 - phi)/a * (-E)
        self._fb = [(1.0 - ph) / a * -e for ph, a, e in zip(self._phi, params.a, e_gain,
                                                             strict=True)]
        self._rhat = list(self.r0)
        self._hist = [[v] * size for v in self.r0]
        self._f = [0.0] * self.n_joints
        self._err = [0.0] * self.n_joints

    def predict(self, r_sample: list[float], f_sample: list[float], n: int) -> list[float]:
        if not 0 <= n <= self.k or n >= self._size:
            n = self._clamp(n)
        slot = (self.k - n) % self._size
        for j in range(self.n_joints):
            self._f[j] = f_sample[j]
            self._err[j] = r_sample[j] - self._hist[j][slot]
        return list(self._rhat)

    def commit(self, u: list[float]) -> None:
        self.k += 1
        slot = self.k % self._size
        for j in range(self.n_joints):
            ph = self._phi[j]
            v = (ph * self._rhat[j] + (1.0 - ph) * (u[j] + self._f[j] / self._k_gain[j])
                 + self._fb[j] * self._err[j])
            self._rhat[j] = v
            self._hist[j][slot] = v


register_predictor(ConventionalPredictor)  # a call, not a decorator: mypyc compiles the class
