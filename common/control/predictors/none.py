"""No prediction (the controller of [4]): rhat(k) = r(k - N), the newest received."""

from __future__ import annotations

from common.control.predictors.base import Predictor, register_predictor


class NoPredictor(Predictor):
    name = "none"

    def predict(self, r_sample: list[float], f_sample: list[float], n: int) -> list[float]:
        return list(r_sample)


register_predictor(NoPredictor)  # a call, not a decorator: mypyc compiles the class
