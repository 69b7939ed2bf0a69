"""Seeded, independent random streams for the link models.

Each random part of a link (jitter, loss, duplication, ...) draws from its own stream,
derived from the link seed and a fixed stream id with :class:`numpy.random.SeedSequence`.
Changing one part's configuration therefore never shifts the random numbers another
part sees: the same seed gives the same jitter realisation with or without loss, which
keeps parameter sweeps paired. Draws are made in blocks for speed; the sequence of
values depends only on the seed and the stream id.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

# Stream ids: fixed forever, so that seeds stay reproducible across versions.
STREAM_JITTER = 1
STREAM_LOSS = 2
STREAM_DUPLICATE = 3
STREAM_DUPLICATE_JITTER = 4

_BLOCK = 1024


def make_generator(seed: int | None, stream: int) -> np.random.Generator:
    """A PCG64 generator for ``stream`` of ``seed`` (``None``: fresh OS entropy)."""
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(stream,))))


class BlockStream:
    """Scalar draws served from blocks produced by ``draw(generator, n)``."""

    def __init__(self, generator: np.random.Generator,
                 draw: Callable[[np.random.Generator, int], np.ndarray],
                 block: int = _BLOCK) -> None:
        self._gen = generator
        self._draw = draw
        self._block = block
        self._buf: list[float] = []
        self._i = 0

    def next(self) -> float:
        if self._i >= len(self._buf):
            self._buf = self._draw(self._gen, self._block).tolist()
            self._i = 0
        value = self._buf[self._i]
        self._i += 1
        return value


def uniform_stream(seed: int | None, stream: int) -> BlockStream:
    """Uniform draws in [0, 1)."""
    return BlockStream(make_generator(seed, stream), lambda g, n: g.random(n))
