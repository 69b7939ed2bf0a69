"""The relay's jitter, draw by draw and in closed form (``netem/jitter.py``).

The standardising moments are checked against numerical integration over the quantile
(scipy's ``quad``), not the module's own closed forms and Simpson sum; each shape's draw
is checked at known quantiles with a scripted generator; the AR(1) recursion
x_k = rho x_(k-1) + sqrt(1 - rho^2) eps_k (stationary start x_1 = eps_1) and the
duplicate's sibling value are checked step by step with scripted innovations; the
measured-histogram table against its documented CSV layout and inverse CDF.
"""

from __future__ import annotations

import math
from pathlib import Path
from statistics import NormalDist

import numpy as np
import pytest
from scipy import integrate

from netem import ConfigError
from netem.jitter import (
    JITTER_DISTRIBUTIONS,
    PARETO_ALPHA,
    PARETO_CLIP,
    JitterConfig,
    JitterProcess,
    NormalJitter,
    ParetoJitter,
    ParetoNormalJitter,
    TableJitter,
    UniformJitter,
    _clipped_pareto_moments,
    _open_uniform,
    _pareto_quantile,
    _paretonormal_moments,
    read_delay_table,
)

Q_CLIP = 1.0 - PARETO_CLIP ** -3.0  # the quantile at which netem's pareto table saturates


def pareto_q(q: float) -> float:
    """Pareto(scale 1, alpha 3) quantile, clipped at 4.5 (netem's table)."""
    return min((1.0 - q) ** (-1.0 / 3.0), 4.5)


def moments(f) -> tuple[float, float]:
    """Mean and variance of f(U), U uniform on (0, 1), by adaptive quadrature."""
    pts = [Q_CLIP]
    mean = integrate.quad(f, 0.0, 1.0, points=pts, limit=400, epsabs=1e-13)[0]
    second = integrate.quad(lambda q: f(q) ** 2, 0.0, 1.0, points=pts, limit=400,
                            epsabs=1e-13)[0]
    return mean, second - mean**2


class ScriptedGen:
    """Stands for numpy's Generator: returns the given values, whatever is asked."""

    def __init__(self, ints=None, uniforms=None, normals=None) -> None:
        self.ints, self.uniforms, self.normals = ints, uniforms, normals
        self.calls: list[tuple] = []

    def integers(self, lo, hi, size, dtype):
        self.calls.append(("integers", lo, hi, size, dtype))
        return np.asarray(self.ints[:size], dtype=np.int64)

    def random(self, n):
        return np.asarray(self.uniforms[:n])

    def standard_normal(self, n):
        return np.asarray(self.normals[:n])


# -- the moments and shapes ---------------------------------------------------------------

def test_constants_are_netems_table() -> None:
    assert PARETO_ALPHA == 3.0 and PARETO_CLIP == 4.5
    assert set(JITTER_DISTRIBUTIONS) == {"uniform", "normal", "pareto", "paretonormal", "table"}


def test_clipped_pareto_moments_by_quadrature() -> None:
    mean, var = moments(pareto_q)
    got_mean, got_var = _clipped_pareto_moments()
    assert got_mean == pytest.approx(mean, rel=1e-9)
    assert got_var == pytest.approx(var, rel=1e-9)


def test_paretonormal_moments_by_quadrature() -> None:
    inv = NormalDist().inv_cdf
    mean, var = moments(lambda q: 0.25 * inv(min(max(q, 1e-300), 1 - 1e-16)) + pareto_q(q)
                        - 1.5)
    got_mean, got_var = _paretonormal_moments()
    assert got_mean == pytest.approx(mean, abs=1e-9)
    assert got_var == pytest.approx(var, rel=1e-7)


def test_open_uniform_stays_inside_the_interval() -> None:
    top = (1 << 53) - 1
    gen = ScriptedGen(ints=[0, 1, top])
    u = _open_uniform(gen, 3)
    assert gen.calls == [("integers", 0, 1 << 53, 3, np.int64)]
    assert u.tolist()[:2] == [0.5 / 2**53, 1.5 / 2**53]
    # (2^53 - 1 + 0.5) / 2^53 rounds to 1.0 in binary64: the top draw is the largest
    # double below 1 instead, so the normal quantile of paretonormal stays finite
    assert u[2] == math.nextafter(1.0, 0.0)
    assert u.min() > 0.0 and u.max() < 1.0
    out = ParetoNormalJitter().draw(ScriptedGen(ints=[0, top]), 2)
    assert np.all(np.isfinite(out))


def test_pareto_quantile() -> None:
    q = np.array([0.0, 0.875, 1.0 - 1.0 / 27.0, Q_CLIP - 1e-9, Q_CLIP + 1e-6, 1.0 - 1e-15])
    assert _pareto_quantile(q) == pytest.approx([1.0, 2.0, 3.0, 4.5, 4.5, 4.5], abs=1e-6)
    assert _pareto_quantile(np.array([0.5]))[0] == pytest.approx(2 ** (1 / 3))


def test_uniform_is_symmetric_on_root_three() -> None:
    out = UniformJitter().draw(ScriptedGen(uniforms=[0.0, 0.25, 0.5, 1.0]), 4)
    assert out == pytest.approx([-math.sqrt(3), -math.sqrt(3) / 2, 0.0, math.sqrt(3)])


def test_normal_passes_the_generators_normals() -> None:
    assert NormalJitter().draw(ScriptedGen(normals=[0.3, -1.2]), 2).tolist() == [0.3, -1.2]


def ints_for(q: list[float]) -> list[int]:
    """The integers whose open-uniform value is (close to) q."""
    return [int(v * 2**53) for v in q]


def test_pareto_draw_is_the_standardised_quantile() -> None:
    q = [0.01, 0.5, 0.875, 0.99, 0.999]
    ints = ints_for(q)
    qq = [(i + 0.5) / 2**53 for i in ints]
    mean, var = moments(pareto_q)
    out = ParetoJitter().draw(ScriptedGen(ints=ints), len(q))
    assert out == pytest.approx([(pareto_q(v) - mean) / math.sqrt(var) for v in qq],
                                rel=1e-9)


def test_paretonormal_draw_mixes_at_the_same_quantile() -> None:
    q = [0.001, 0.2, 0.5, 0.9, 0.995]
    ints = ints_for(q)
    qq = [(i + 0.5) / 2**53 for i in ints]
    inv = NormalDist().inv_cdf
    mean, var = moments(lambda v: 0.25 * inv(min(max(v, 1e-300), 1 - 1e-16)) + pareto_q(v)
                        - 1.5)
    out = ParetoNormalJitter().draw(ScriptedGen(ints=ints), len(q))
    want = [(0.25 * inv(v) + pareto_q(v) - 1.5 - mean) / math.sqrt(var) for v in qq]
    assert out == pytest.approx(want, rel=1e-7, abs=1e-9)


# -- the config ---------------------------------------------------------------------------

def test_config_defaults_and_limits() -> None:
    cfg = JitterConfig()
    assert (cfg.distribution, cfg.sigma_ms, cfg.correlation, cfg.path) == ("normal", 0.0,
                                                                          0.0, "")
    assert cfg.max_extra_s == 0.0
    assert JitterConfig(correlation=0.999).correlation == 0.999
    for bad in (1.0, -0.01):
        with pytest.raises(ConfigError) as ei:
            JitterConfig(correlation=bad)
        assert str(ei.value) == f"correlation: must be in [0, 1), got {bad!r}"
    with pytest.raises(ConfigError) as ei:
        JitterConfig(sigma_ms=-1.0)
    assert str(ei.value) == "sigma_ms: must be >= 0, got -1.0"
    with pytest.raises(ConfigError) as ei:
        JitterConfig(distribution="uniform", path="hist.csv")
    assert str(ei.value) == 'path: is only used with distribution = "table"'
    with pytest.raises(ConfigError) as ei:
        JitterConfig(distribution="gauss")
    assert str(ei.value).startswith("distribution: unknown value 'gauss'; allowed values: ")


# -- the table ----------------------------------------------------------------------------

def table(tmp_path: Path, text: str, name: str = "hist.csv") -> str:
    path = tmp_path / name
    path.write_text(text)
    read_delay_table.cache_clear()
    return str(path)


def test_table_reads_sums_and_sorts(tmp_path: Path) -> None:
    path = table(tmp_path, "# measured\n Delay_ms , Probability\n30,0.25\n10,0.5\n\n"
                           "  # late\n30,0.25\n")
    delays, cdf = read_delay_table(path)
    assert delays == (0.010, 0.030) and cdf == (0.5, 1.0)
    # no header, probabilities 0.9995 in total: normalised, within 1e-3
    path = table(tmp_path, "5,0.2\n0,0.6995\n7,0.1\n", "b.csv")
    delays, cdf = read_delay_table(path)
    assert delays == (0.0, 0.005, 0.007)
    assert cdf == pytest.approx((0.6995 / 0.9995, (0.6995 + 0.2) / 0.9995, 1.0))
    assert cdf[-1] == 1.0
    assert JitterConfig(distribution="table", path=path).max_extra_s == 0.007


@pytest.mark.parametrize("text, problem", [
    ("delay_ms,probability\n", "{p!r} has no delay_ms,probability rows"),
    ("10,0.5\n20,x\n", "{p!r} line 2: expected delay_ms,probability numbers, got ['20', 'x']"),
    ("10\n", "{p!r} line 1: expected delay_ms,probability numbers, got ['10']"),
    ("# c\n-1,1.0\n", "{p!r} line 2: delay_ms must be a finite number >= 0, got ['-1', '1.0']"),
    ("inf,1.0\n", "{p!r} line 1: delay_ms must be a finite number >= 0, got ['inf', '1.0']"),
    ("1,nan\n", "{p!r} line 1: delay_ms must be a finite number >= 0, got ['1', 'nan']"),
    ("1,1.5\n2,-0.5\n", "{p!r} line 2: probability -0.5 is negative"),
    ("1,0.5\n2,0.4989\n", "{p!r}: probabilities sum to 0.9989, not 1 (within 1e-3)"),
    ("1,0.5\n2,0.5011\n", "{p!r}: probabilities sum to 1.0011, not 1 (within 1e-3)"),
])
def test_bad_table_is_one_line_naming_the_file(tmp_path: Path, text: str,
                                               problem: str) -> None:
    path = table(tmp_path, text)
    with pytest.raises(ConfigError) as ei:
        read_delay_table(path)
    assert str(ei.value) == "path: " + problem.format(p=path)


def test_table_within_the_tolerance_and_zero_probabilities(tmp_path: Path) -> None:
    assert read_delay_table(table(tmp_path, "1,0.5\n2,0.5009\n"))[0] == (0.001, 0.002)
    assert read_delay_table(table(tmp_path, "1,0.5\n2,0.4991\n3,0\n", "z.csv"))[0] == \
        (0.001, 0.002, 0.003)


def test_table_file_problems(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as ei:
        read_delay_table("")
    assert str(ei.value) == ('path: is required for distribution "table": a CSV of '
                             'delay_ms,probability rows')
    missing = str(tmp_path / "none.csv")
    with pytest.raises(ConfigError) as ei:
        read_delay_table(missing)
    assert str(ei.value) == f"path: cannot read delay table {missing!r}: FileNotFoundError"
    (tmp_path / "bin.csv").write_bytes(b"\xff\xfe1,1\n")
    with pytest.raises(ConfigError) as ei:
        read_delay_table(str(tmp_path / "bin.csv"))
    assert str(ei.value).endswith(": UnicodeDecodeError")


def test_table_quantile_is_the_smallest_delay_reaching_u(tmp_path: Path) -> None:
    path = table(tmp_path, "10,0.25\n20,0.5\n40,0.25\n")
    t = TableJitter(path)
    u = np.array([1e-9, 0.25, 0.2500001, 0.75, 0.75000001, 1.0])
    assert t.quantile(u).tolist() == [0.010, 0.010, 0.020, 0.020, 0.040, 0.040]
    assert TableJitter().quantile(np.array([0.3])).tolist() == [0.0]
    assert TableJitter().delays_s == (0.0,) and TableJitter().cdf == (1.0,)
    assert t.draw(ScriptedGen(normals=[0.1, 0.2]), 2).tolist() == [0.1, 0.2]


# -- the AR(1) process ------------------------------------------------------------------------

class Innovations:
    def __init__(self, values: list[float]) -> None:
        self.values = list(values)

    def next(self) -> float:
        return self.values.pop(0)


def process(cfg: JitterConfig, eps: list[float], sib: list[float]) -> JitterProcess:
    p = JitterProcess(cfg, seed=1, stream=1, sibling_stream=4)
    p._eps, p._eps_sib = Innovations(eps), Innovations(sib)  # scripted innovations
    return p


@pytest.mark.parametrize("rho", [0.0, 0.6])
def test_ar1_recursion_and_the_sibling(rho: float) -> None:
    sigma = 0.004
    eps = [0.5, -1.0, 2.0, 0.25]
    sib = [1.5, -0.5]
    p = process(JitterConfig(sigma_ms=4.0, correlation=rho), eps, sib)
    gain = math.sqrt(1 - rho**2)
    x = eps[0]
    got = [p.next()]
    want = [sigma * x]
    got.append(p.next())
    x = rho * x + gain * eps[1]
    want.append(sigma * x)
    # a duplicate's copy: correlated with the current value, the process not advanced
    got.append(p.sibling())
    want.append(sigma * (rho * x + gain * sib[0]))
    got.append(p.next())
    x = rho * x + gain * eps[2]
    want.append(sigma * x)
    assert got == pytest.approx(want, abs=1e-15)


def test_the_sibling_of_the_first_packet_is_its_own_draw() -> None:
    p = process(JitterConfig(sigma_ms=2.0, correlation=0.9), [], [0.7])
    assert p.sibling() == pytest.approx(0.002 * 0.7)


def test_zero_sigma_draws_nothing() -> None:
    p = process(JitterConfig(sigma_ms=0.0, correlation=0.5), [], [])
    assert not p.enabled
    assert p.next() == 0.0 and p.sibling() == 0.0  # no innovation consumed
    assert process(JitterConfig(sigma_ms=1e-9), [0.0], []).enabled


def test_table_process_is_a_gaussian_copula(tmp_path: Path) -> None:
    path = table(tmp_path, "10,0.25\n20,0.5\n40,0.25\n")
    p = process(JitterConfig(distribution="table", path=path, sigma_ms=0.0, correlation=0.5),
                [-1.0, 0.0, 3.0], [2.0])
    assert p.enabled
    phi = NormalDist().cdf
    x1 = -1.0
    x2 = 0.5 * x1 + math.sqrt(0.75) * 0.0
    x3 = 0.5 * x2 + math.sqrt(0.75) * 3.0
    values = [p.next(), p.next(), p.next()]
    levels = [0.010, 0.020, 0.040]
    cdf = [0.25, 0.75, 1.0]

    def inv(u: float) -> float:
        return next(d for d, c in zip(levels, cdf, strict=True) if c >= u)

    assert values == [inv(phi(x1)), inv(phi(x2)), inv(phi(x3))]
    assert phi(x1) < 0.25 and 0.25 < phi(x2) < 0.75 and phi(x3) > 0.75  # each level once
    assert p.sibling() == inv(phi(0.5 * x3 + math.sqrt(0.75) * 2.0))


def test_table_copula_boundary_uses_the_normal_cdf(tmp_path: Path) -> None:
    """x = -0.75: Phi(x) = 0.227 is below the first level's 0.25, so the draw is 10 ms
    (an erfc(-x / sqrt 3) in place of the normal CDF would give 0.270 and 20 ms)."""
    path = table(tmp_path, "10,0.25\n20,0.5\n40,0.25\n")
    p = process(JitterConfig(distribution="table", path=path), [-0.75, -0.6], [])
    assert NormalDist().cdf(-0.75) < 0.25 < NormalDist().cdf(-0.6)
    assert [p.next(), p.next()] == [0.010, 0.020]


def test_table_process_draws_the_tables_frequencies(tmp_path: Path) -> None:
    path = table(tmp_path, "10,0.25\n20,0.5\n40,0.25\n")
    p = JitterProcess(JitterConfig(distribution="table", path=path), seed=9, stream=1,
                      sibling_stream=4)
    values = np.array([p.next() for _ in range(4000)])
    for level, prob in ((0.010, 0.25), (0.020, 0.5), (0.040, 0.25)):
        share = float(np.mean(values == level))
        assert abs(share - prob) < 4 * math.sqrt(prob * (1 - prob) / 4000), level
    assert set(values.tolist()) == {0.010, 0.020, 0.040}


def test_a_registered_distribution_is_selectable() -> None:
    from netem.jitter import JitterDistribution, register_distribution

    class Zero(JitterDistribution):
        name = "test-zero"

        def draw(self, gen, n):
            return np.zeros(n)

    try:
        assert register_distribution(Zero) is Zero
        assert JITTER_DISTRIBUTIONS["test-zero"] is Zero
        p = JitterProcess(JitterConfig(distribution="test-zero", sigma_ms=3.0), 1, 1, 4)
        assert p.next() == 0.0
    finally:
        JITTER_DISTRIBUTIONS.pop("test-zero", None)


def test_processes_of_other_streams_differ_and_the_same_repeat() -> None:
    cfg = JitterConfig(sigma_ms=1.0)
    a = JitterProcess(cfg, 3, 1, 4)
    b = JitterProcess(cfg, 3, 1, 4)
    c = JitterProcess(cfg, 3, 2, 4)
    sa = [a.next() for _ in range(5)]
    assert sa == [b.next() for _ in range(5)]
    assert sa != [c.next() for _ in range(5)]
    assert a.config is cfg
    # the duplicates' stream is seeded too: the same seed, the same sibling values
    assert JitterProcess(cfg, 3, 1, 4).sibling() == JitterProcess(cfg, 3, 1, 4).sibling()
    d = JitterProcess(cfg, 3, 1, 5)
    d_first = [d.next() for _ in range(5)]
    assert d_first == sa and d.sibling() != JitterProcess(cfg, 3, 1, 4).sibling()


@pytest.mark.parametrize("name", ["uniform", "normal", "pareto", "paretonormal", "table"])
def test_each_shape_draws_a_block_of_n(name: str) -> None:
    """A real generator: ``draw(gen, n)`` is n samples (the block the stream serves)."""
    dist = JITTER_DISTRIBUTIONS[name]()
    for n in (1, 7):
        out = dist.draw(np.random.default_rng(4), n)
        assert isinstance(out, np.ndarray) and out.shape == (n,)
        assert np.all(np.isfinite(out))
