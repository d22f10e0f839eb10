"""Random streams of the simulator: one generator per ring, and its two children.

Random numbers come from one :class:`numpy.random.Generator` per environment, spawned
from ``SeedSequence(seed)`` (:func:`spawn_generators`), and its two children, one
stream of standard normals and one of uniforms (:class:`BatchedGenerator`);
environment ``b`` draws only from its own, so its trajectory does not depend on how
many environments run beside it. Per step and environment the uniform stream serves,
in this order, N values per tabular policy driver, N for the motion and one per
collider (its lane); the normal stream N (one per vehicle, for maintain and hard
actions). The placement of a new episode comes from the environment's generator itself.

The compiled step draws from the same children (:func:`generator_list` hands them over
as numba typed lists): numba's ``Generator.random`` and ``standard_normal`` advance the
same bit generator and give the same values as numpy's (``tests/test_sim_core.py``
checks it), so a stream is one sequence whichever side draws from it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numba as nb
import numpy as np
import numpy.typing as npt
from numba import typed

FloatArray = npt.NDArray[np.float64]


class RandomSource(Protocol):
    """What drivers and :func:`sample_acceleration` draw from: a Generator or a batch of them."""

    def random(self, size: Any = ...) -> Any: ...

    def standard_normal(self, size: Any = ...) -> Any: ...

    def uniform(self, low: Any = ..., high: Any = ..., size: Any = ...) -> Any: ...


def spawn_generators(
    seed: int | np.random.SeedSequence | None, n: int
) -> list[np.random.Generator]:
    """``n`` independent generators; the b-th does not depend on ``n``."""
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    return [np.random.default_rng(child) for child in ss.spawn(n)]


class BatchedGenerator:
    """A :class:`RandomSource` whose draws of shape ``(B, ...)`` take row b from env b's streams.

    Shared code that takes one generator (``sample_acceleration``, drivers) can then
    serve all environments in one vectorised call while each environment's streams
    stay its own: row b is drawn from env b's generators only, so an environment's run
    does not depend on how many run beside it.

    Each kind of draw (``random``, ``standard_normal``) of env b has its own generator,
    a child of env b's generator (:meth:`numpy.random.Generator.spawn`; the parent's own
    stream is untouched). Per kind and env the values are then exactly that child's
    sequence, however the takes are cut: ``standard_normal(4)`` then ``(3)`` gives the
    first 7 values of ``standard_normal(7)``. The compiled step draws from the same
    children (:attr:`compiled`), inside the kernel, so a stream is one sequence
    whichever side takes from it.
    """

    def __init__(self, generators: Sequence[np.random.Generator]) -> None:
        self.generators = list(generators)
        kids = [g.spawn(2) for g in self.generators]
        self._kids = {"random": [k[0] for k in kids], "normal": [k[1] for k in kids]}
        self.compiled = generator_list(self._kids["normal"] + self._kids["random"])
        """The children as one numba typed list, for the kernel: env b's normals at b, its
        uniforms at B + b (one list: numba recognises each typed list argument of a call
        through a slow path, some microseconds)."""

    def _shape(self, size: Any) -> tuple[int, ...]:
        if isinstance(size, (int, np.integer)):
            shape: tuple[int, ...] = (int(size),)
        else:
            shape = tuple(int(s) for s in size)
        if not shape or shape[0] != len(self.generators):
            raise ValueError(
                f"draws must have shape (B, ...) with B = {len(self.generators)}, got {shape}"
            )
        return shape

    def _take(self, kind: str, size: Any) -> FloatArray:
        shape = self._shape(size)
        m = int(np.prod(shape[1:], dtype=np.int64))
        out = np.empty((shape[0], m))
        for b, g in enumerate(self._kids[kind]):
            if kind == "normal":
                g.standard_normal(out=out[b])
            else:
                g.random(out=out[b])
        return out.reshape(shape)

    def random(self, size: Any = None) -> FloatArray:
        return self._take("random", size)

    def standard_normal(self, size: Any = None) -> FloatArray:
        return self._take("normal", size)

    def random_ragged(self, counts: npt.ArrayLike) -> list[FloatArray]:
        """``counts[b]`` uniforms of env b each (e.g. one per collider of the env)."""
        c = np.asarray(counts, dtype=np.int64)
        if c.shape != (len(self.generators),) or (c.size and c.min() < 0):
            raise ValueError(f"counts must be {len(self.generators)} non-negative integers")
        return [g.random(int(n)) for g, n in zip(self._kids["random"], c.tolist(), strict=True)]

    def uniform(self, low: Any = 0.0, high: Any = 1.0, size: Any = None) -> FloatArray:
        if np.ndim(low) or np.ndim(high):
            raise ValueError("BatchedGenerator.uniform takes scalar bounds")
        # Generator.uniform is low + (high - low) * (the draw of random()): same values
        out = self.random(size)
        out *= float(high) - float(low)
        out += float(low)
        return out


_GENERATOR = nb.typeof(np.random.default_rng(0))


def generator_list(generators: list[np.random.Generator]) -> typed.List:
    """``generators`` as a numba typed list, the form :func:`step` draws from.

    The list refers to the same bit generators (not copies): draws in a kernel advance
    the Python objects' streams, which the caller keeps alive.
    """
    out = typed.List.empty_list(_GENERATOR)
    for g in generators:
        out.append(g)
    return out
