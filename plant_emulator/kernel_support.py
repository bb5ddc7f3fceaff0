"""Support for the compiled (numba) kernels of the wind and sensor models.

* :class:`DrawStream`: random draws pre-drawn in blocks and consumed in order;
* :func:`fma`: fused multiply-add, to reproduce what numpy's ``@`` (BLAS) computes.

Random draws. A numpy ``Generator`` fills an array one value after the other, so drawing ``n``
values in one call, or in several calls that add up to ``n``, gives the same values in the same
order. A :class:`DrawStream` uses this: it draws one kind of value (standard normals, uniforms,
geometric integers) from one generator a block at a time, and the compiled kernels read the
block in order. Output therefore does not depend on the block size or on how the caller cuts
time into chunks, and is the same as drawing per call; a stream must be the only user of its
generator once it is created.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, cast

import numba as nb
import numpy as np
from numpy.typing import NDArray

DEFAULT_BLOCK = 4096
"""Values drawn per refill (at least; more when one reservation needs more)."""


class DrawStream:
    """Values of one kind from one generator, pre-drawn in blocks and read strictly in order.

    Use: ``buf, pos = stream.claim(n)`` and read ``buf[pos : pos + n]`` (typically inside a compiled
    kernel); or, when the kernel decides how many it reads, ``buf = stream.reserve(n)``, read from
    ``stream.pos`` on, then ``stream.consume(used)``.
    """

    __slots__ = ("_block", "_draw", "pos", "values")

    def __init__(self, draw: Callable[[int], NDArray[np.generic]], block: int = DEFAULT_BLOCK) -> None:
        self._draw = draw
        self._block = int(block)
        self.values: NDArray[np.generic] = draw(0)
        """The current block (1-D); unread values start at :attr:`pos`."""
        self.pos = 0
        """Index in :attr:`values` of the next unread value."""

    def reserve(self, n: int) -> NDArray[np.generic]:
        """Return the buffer, refilled if needed so that it holds at least ``n`` unread values from ``pos``."""
        if self.pos + n > self.values.shape[0]:
            self._refill(n)
        return self.values

    def claim(self, n: int) -> tuple[NDArray[np.generic], int]:
        """Reserve ``n`` values and mark them read: the buffer and the index of the first of them."""
        if self.pos + n > self.values.shape[0]:
            self._refill(n)
        pos = self.pos
        self.pos = pos + n
        return self.values, pos

    def _refill(self, n: int) -> None:
        """Keep the unread values and append a new block (at least ``n`` values) drawn after them."""
        self.values = np.concatenate((self.values[self.pos:], self._draw(max(n, self._block))))
        self.pos = 0

    def consume(self, n: int) -> None:
        """Mark ``n`` reserved values as read."""
        self.pos += n

    def take(self, n: int) -> NDArray[np.generic]:
        """The next ``n`` values (a copy), marked as read."""
        buf, pos = self.claim(n)
        return buf[pos:pos + n].copy()


def normal_stream(rng: np.random.Generator, block: int = DEFAULT_BLOCK) -> DrawStream:
    """Standard normal float64 values from ``rng``."""
    return DrawStream(rng.standard_normal, block)


def uniform_stream(rng: np.random.Generator, block: int = DEFAULT_BLOCK) -> DrawStream:
    """Uniform float64 values in [0, 1) from ``rng``."""
    return DrawStream(rng.random, block)


def geometric_stream(rng: np.random.Generator, p: float, block: int = DEFAULT_BLOCK) -> DrawStream:
    """Geometric int64 values (number of trials to the first success, >= 1) with success probability ``p``."""
    # a partial of the bound method (not a closure), so that deep copies also copy the generator
    draw = cast(Callable[[int], NDArray[np.int64]], partial(rng.geometric, p))
    return DrawStream(draw, block)


@nb.extending.intrinsic
def _fma_intrinsic(typingctx: Any, a: Any, b: Any, c: Any) -> Any:  # pragma: no cover - compile time
    sig = nb.float64(nb.float64, nb.float64, nb.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.fma(*args)

    return sig, codegen


@nb.njit(cache=True)
def fma(a, b, c):  # pragma: no cover - compiled
    """``a * b + c`` rounded once (LLVM's ``llvm.fma``: one instruction on CPUs with FMA).

    The BLAS behind numpy's ``@`` (OpenBLAS) forms the products of a matrix of two or more rows
    with a 3-column one as ``fma(a2, b2, fma(a1, b1, a0 * b0))``; the kernels that replaced such
    products use the same chain, so they reproduce the former vectorised code bit for bit (numpy's
    one-row product takes another path, which differed from it by an ulp; the kernels use one
    formula for every row, so their output is bit-for-bit chunk invariant).
    """
    return _fma_intrinsic(float(a), float(b), float(c))  # type: ignore[call-arg]


@nb.njit(cache=True)
def dot3(a0, a1, a2, b0, b1, b2):  # pragma: no cover - compiled
    """``a · b`` for 3-vectors, accumulated as OpenBLAS does (see :func:`fma`)."""
    return fma(a2, b2, fma(a1, b1, a0 * b0))
