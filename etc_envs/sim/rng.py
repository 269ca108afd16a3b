"""Random-number generators for batches whose environments must draw alike or apart.

* :class:`RepeatedGenerator`: a batch of ``repeats`` copies of the same ``E`` episodes
  (paired evaluation of several triggers in one run): every draw is made for ``E``
  environments and tiled.
* :class:`PerEnvGenerator`: one generator per environment (Gymnasium's vector seeding
  convention): a draw for ``B`` environments is ``B`` one-environment draws, stacked.

Both offer the subset of ``numpy.random.Generator`` the simulator, the references, the
dynamics and the triggers use (``uniform``, ``random``, ``standard_normal``, ``integers``,
``choice``, ``spawn``), for draws whose leading axis is the batch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike

from etc_envs.checks import UsageError

__all__ = ["RepeatedGenerator", "PerEnvGenerator", "Generators", "episode_seeds", "FUTURE_TAG",
           "check_seed"]

#: The spawn-key entry that marks a sampled future's streams (:meth:`Generators.future`);
#: episode seeds are spawned with small indices, so no episode draws from such a stream.
FUTURE_TAG = 0x66757475   # "futu"

#: A draw's ``size``, as numpy takes it (but a draw here is batched: ``None`` fails).
Size = int | Sequence[int] | None


def episode_seeds(seed: int, episodes: int) -> list[np.random.SeedSequence]:
    """One seed per episode, spawned by index from ``SeedSequence(seed)``: nested sets.

    Episode ``k`` of ``seed`` is the same whatever the number of episodes (or the batch it
    runs in): ``episode_seeds(s, 8)`` is the start of ``episode_seeds(s, 32)``. Pass the list
    as a simulator's ``seed`` (one generator per episode).

    Raises:
        ValueError: a negative seed or fewer than one episode.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise UsageError(f"seed must be a non-negative integer, got {seed!r}")
    if int(episodes) < 1:
        raise UsageError(f"episodes must be >= 1, got {episodes}")
    return np.random.SeedSequence(int(seed)).spawn(int(episodes))


class RepeatedGenerator:
    """A ``numpy.random.Generator`` for a batch made of ``repeats`` copies of the same episodes.

    Every draw whose leading axis is the batch size ``B = repeats·E`` is made for ``E``
    environments and tiled, so environment ``k·E + e`` receives exactly what environment
    ``e`` of a batch of ``E`` seeded alike receives: copy ``k`` of episode ``e`` is the same
    episode (initial state, reference, noise, losses) for every ``k``. Draws of another
    shape are refused (they would break the pairing).
    """

    def __init__(self, generator: np.random.Generator, repeats: int, batch: int) -> None:
        if batch % repeats:
            raise UsageError(f"a batch of {batch} is not {repeats} equal copies")
        self.generator, self.repeats, self.batch = generator, int(repeats), int(batch)

    def _tiled(self, draw: Callable[..., np.ndarray], size: Any, *args: Any,
               **kwargs: Any) -> np.ndarray:
        shape = (size,) if isinstance(size, (int, np.integer)) else tuple(size)
        if not shape or shape[0] != self.batch:
            raise UsageError(f"a repeated batch draws with leading axis {self.batch}, got "
                             f"size {shape} (partial resets are not paired)")
        one = draw(*args, size=(self.batch // self.repeats,) + shape[1:], **kwargs)
        return np.tile(one, (self.repeats,) + (1,) * (len(shape) - 1))

    def uniform(self, low: ArrayLike = 0.0, high: ArrayLike = 1.0,  # noqa: D102
                size: Size = None) -> np.ndarray:
        return self._tiled(self.generator.uniform, size, low, high)

    def random(self, size: Size = None) -> np.ndarray:  # noqa: D102
        return self._tiled(self.generator.random, size)

    def standard_normal(self, size: Size = None) -> np.ndarray:  # noqa: D102
        return self._tiled(self.generator.standard_normal, size)

    def integers(self, low: ArrayLike, high: ArrayLike | None = None,  # noqa: D102
                 size: Size = None) -> np.ndarray:
        return self._tiled(self.generator.integers, size, low, high)

    def choice(self, a: ArrayLike, size: Size = None) -> np.ndarray:  # noqa: D102
        return self._tiled(self.generator.choice, size, a)

    def spawn(self, n: int) -> list[RepeatedGenerator]:  # noqa: D102
        return [RepeatedGenerator(g, self.repeats, self.batch)
                for g in self.generator.spawn(n)]

    def __deepcopy__(self, memo: dict[int, Any]) -> RepeatedGenerator:
        out = RepeatedGenerator.__new__(RepeatedGenerator)
        memo[id(self)] = out
        out.generator = _copy_generator(self.generator, memo)
        out.repeats, out.batch = self.repeats, self.batch
        return out


class PerEnvGenerator:
    """One ``numpy.random.Generator`` per environment of a batch, drawn as one.

    A draw of shape ``(B, ...)`` is ``B`` draws of shape ``(1, ...)``, one from each
    environment's generator, stacked: environment ``i`` receives exactly what a simulator of
    one environment seeded like generator ``i`` receives. This is what Gymnasium's vector
    seeding convention needs (sub-env ``i`` of ``reset(seed=s)`` is ``reset(seed=s + i)`` of
    one env); it costs one call per environment and draw, so it is meant for the small batches
    of a ``VectorEnv``, not the core's large ones.
    """

    def __init__(self, generators: list[np.random.Generator]) -> None:
        self.generators = list(generators)

    def for_rows(self, rows: np.ndarray) -> PerEnvGenerator:
        """The generators of environments ``rows`` (the same objects: their streams advance)."""
        return PerEnvGenerator([self.generators[int(i)] for i in rows])

    def _draw(self, method: str, size: Any, *args: Any) -> np.ndarray:
        shape = (size,) if isinstance(size, (int, np.integer)) else tuple(size)
        if not shape or shape[0] != len(self.generators):
            raise UsageError(f"per-environment draws need leading axis "
                             f"{len(self.generators)}, got size {shape}")
        return np.concatenate([getattr(g, method)(*args, size=(1,) + shape[1:])
                               for g in self.generators], axis=0)

    def uniform(self, low: ArrayLike = 0.0, high: ArrayLike = 1.0,  # noqa: D102
                size: Size = None) -> np.ndarray:
        return self._draw("uniform", size, low, high)

    def random(self, size: Size = None) -> np.ndarray:  # noqa: D102
        return self._draw("random", size)

    def standard_normal(self, size: Size = None) -> np.ndarray:  # noqa: D102
        return self._draw("standard_normal", size)

    def integers(self, low: ArrayLike, high: ArrayLike | None = None,  # noqa: D102
                 size: Size = None) -> np.ndarray:
        return self._draw("integers", size, low, high)

    def choice(self, a: ArrayLike, size: Size = None) -> np.ndarray:  # noqa: D102
        return self._draw("choice", size, a)

    def spawn(self, n: int) -> list[PerEnvGenerator]:  # noqa: D102
        children = [g.spawn(n) for g in self.generators]
        return [PerEnvGenerator([c[k] for c in children]) for k in range(n)]

    def __deepcopy__(self, memo: dict[int, Any]) -> PerEnvGenerator:
        out = PerEnvGenerator.__new__(PerEnvGenerator)
        memo[id(self)] = out
        out.generators = [_copy_generator(g, memo) for g in self.generators]
        return out


#: A seed sequence to build bit generators from before their state is set: building one
#: from it costs ~5 µs where pickling a generator (``copy.deepcopy``) costs ~50 µs.
_CHEAP_SEED = np.random.SeedSequence(0)


def _copy_generator(generator: Any, memo: dict[int, Any]) -> Any:
    """A deep copy of a ``Generator`` (or of our wrappers of them), state for state.

    Snapshots (:meth:`etc_envs.sim.core.Simulator.snapshot`) copy every generator, and a
    rollout restores one per decision, so this is their hot path: the bit generator's state
    is set on a new one instead of pickling the old. ``memo`` keeps shared generators shared.
    """
    key = id(generator)
    if key in memo:
        return memo[key]
    if isinstance(generator, np.random.Generator):
        old = generator.bit_generator
        new_bits = type(old)(_CHEAP_SEED)
        new_bits.state = old.state
        out: Any = np.random.Generator(new_bits)
    elif isinstance(generator, (PerEnvGenerator, RepeatedGenerator)):
        out = generator.__deepcopy__(memo)
    else:
        import copy

        out = copy.deepcopy(generator, memo)
    memo[key] = out
    return out


def _fresh(seed: Any) -> Any:
    """A ``SeedSequence`` as new (spawning from a generator advances its sequence's count)."""
    if isinstance(seed, np.random.SeedSequence):
        return np.random.SeedSequence(seed.entropy, spawn_key=seed.spawn_key,
                                      pool_size=seed.pool_size)
    return seed


def _one_seed(value: Any) -> bool:
    return bool(isinstance(value, np.random.SeedSequence)
                or (isinstance(value, (int, np.integer))
                    and not isinstance(value, (bool, np.bool_)) and value >= 0))


def check_seed(seed: Any, name: str = "seed") -> None:
    """Refuse what is not a seed, with our error instead of numpy's.

    A seed is ``None`` (fresh entropy), a non-negative integer (not a bool), a
    ``numpy.random.SeedSequence``, or a non-empty list or tuple of those (one per episode;
    no ``None`` in it). A ``Generator`` is not a seed: its stream would be shared.

    Raises:
        TypeError: another kind of value.
        ValueError: a negative integer, or an empty list.
    """
    if seed is None or _one_seed(seed):
        return
    if isinstance(seed, (list, tuple)):
        if not seed:
            raise UsageError(f"{name} must not be an empty list")
        for k, value in enumerate(seed):
            if not _one_seed(value):
                _refuse(value, f"{name}[{k}]", "a non-negative integer or a SeedSequence")
        return
    _refuse(seed, name, "None, a non-negative integer, a SeedSequence or a list of them (one "
                        "per episode)")


def _refuse(value: Any, name: str, accepts: str) -> None:
    if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
        raise UsageError(f"{name} must be a non-negative integer, got {value}")
    raise TypeError(f"{name} must be {accepts}, got {type(value).__name__} {value!r:.60}")


class Generators:
    """A simulator's generator and the motion-disturbance generator spawned from it.

    Args:
        seed: an int (or ``None``) seeds one generator for the batch; a list (ints or
            ``SeedSequence``s, :func:`episode_seeds`) gives every episode a generator of its
            own (:class:`PerEnvGenerator`).
        num_envs: batch size ``B``.
        repeats: the batch is ``repeats`` copies of the same episodes
            (:class:`RepeatedGenerator`); a list then holds one seed per episode
            (``num_envs / repeats``).

    Attributes:
        main: draws for resets, noise, losses and random triggers.
        disturbance: draws for motion disturbances; spawning does not draw from ``main``, so
            its stream is what it would be without disturbances.
    """

    def __init__(self, seed: Any, num_envs: int, repeats: int = 1) -> None:
        check_seed(seed)
        if isinstance(seed, (list, tuple)):
            if len(seed) * repeats != num_envs:
                raise UsageError(f"a list of seeds needs one per episode "
                                 f"({num_envs // repeats}), got {len(seed)}")
            gens = [np.random.default_rng(_fresh(s)) for s in seed]
            inner: Any = PerEnvGenerator(gens)
            #: each episode's seed sequence (or the batch's): what :meth:`future` derives from
            self.keys: Any = [g.bit_generator.seed_seq for g in gens]
        else:
            inner = np.random.default_rng(seed)
            self.keys = inner.bit_generator.seed_seq
        self.num_envs, self.repeats = int(num_envs), int(repeats)
        self._set_main(inner)

    def _set_main(self, inner: Any) -> None:
        self.main: Any = (RepeatedGenerator(inner, self.repeats, self.num_envs)
                          if self.repeats > 1 else inner)
        self.disturbance = self.main.spawn(1)[0]

    def __deepcopy__(self, memo: dict[int, Any]) -> Generators:
        out = Generators.__new__(Generators)
        memo[id(self)] = out
        out.main = _copy_generator(self.main, memo)
        out.disturbance = _copy_generator(self.disturbance, memo)
        out.keys, out.num_envs, out.repeats = self.keys, self.num_envs, self.repeats
        return out

    def future(self, steps: np.ndarray, k: int) -> Generators:
        """Generators for sampled future ``k`` at ``steps``: fresh streams, never these ones.

        Each episode's new generator is seeded from its own seed sequence with the spawn key
        extended by ``(FUTURE_TAG, steps[e], k)``: a stream independent of every stream the
        episode draws from (its own future included), the same for every call with the same
        episode, step and ``k`` (so two candidate decisions see the same future: common
        random numbers) and whatever else the batch holds. A causal rollout
        (``lookahead:...,futures=K``) steps its copies of the simulator on these.

        Args:
            steps: the step count of every environment (``Simulator.steps``), (B,).
            k: which future (0, 1, ...).
        """
        def derive(seq: Any, step: int) -> np.random.Generator:
            key = (*seq.spawn_key, FUTURE_TAG, int(step), int(k))
            return np.random.default_rng(np.random.SeedSequence(
                seq.entropy, spawn_key=key, pool_size=seq.pool_size))

        out = Generators.__new__(Generators)
        out.keys, out.num_envs, out.repeats = self.keys, self.num_envs, self.repeats
        if isinstance(self.keys, list):
            out._set_main(PerEnvGenerator([derive(seq, steps[e])
                                           for e, seq in enumerate(self.keys)]))
        else:
            out._set_main(derive(self.keys, steps[0]))
        return out

    def for_rows(self, rows: np.ndarray | None) -> Any:
        """The generator a reset of environments ``rows`` draws from (``None``: all)."""
        if rows is not None and isinstance(self.main, PerEnvGenerator):
            return self.main.for_rows(rows)   # a partial reset draws from its own generators
        return self.main

    def reseed(self, index: int, seed: int) -> None:
        """Give environment ``index`` a fresh generator seeded ``seed``.

        Raises:
            ValueError: the generators are not per environment (seed with a list first).
        """
        if not isinstance(self.main, PerEnvGenerator):
            raise UsageError("reseed needs per-environment generators: reset(seed=[...]) "
                             "first")
        gen = np.random.default_rng(seed)
        self.main.generators[index] = gen
        # spawned from a PerEnvGenerator main, so one too
        cast(PerEnvGenerator, self.disturbance).generators[index] = gen.spawn(1)[0]
        self.keys = list(self.keys)   # (a copy: snapshots share the old list)
        self.keys[index] = gen.bit_generator.seed_seq
