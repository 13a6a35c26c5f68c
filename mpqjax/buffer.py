"""Fixed-size FIFO replay buffer as a pytree (paper sec. 5: 1500 for cartpole, 3000 otherwise).

The buffer stores any pytree of transitions: every leaf gets a leading axis of ``capacity``. The
oldest entry is overwritten once it is full, so with the paper's practical modification the Q-net
regresses onto the most recent MPC targets.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp


class Buffer(NamedTuple):
    """data: pytree with leaves [N, ...]; insert: [] next write index; size: [] filled rows."""

    data: Any
    insert: jax.Array
    size: jax.Array


def init(example: Any, capacity: int) -> Buffer:
    """An empty buffer for items shaped like ``example`` (a pytree of arrays without batch axis)."""
    if capacity < 1:
        raise ValueError(f"buffer capacity must be >= 1, got {capacity}")
    data = jax.tree.map(lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.asarray(x).dtype),
                        example)
    return Buffer(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def capacity(buffer: Buffer) -> int:
    """Static capacity N."""
    return jax.tree.leaves(buffer.data)[0].shape[0]


def add(buffer: Buffer, item: Any, valid: chex.Numeric = True) -> Buffer:
    """Writes one item at the insert position; with ``valid`` False the buffer is unchanged.

    ``valid`` may be traced, so a scan can skip transitions (e.g. across an episode reset)
    without a branch.
    """
    n = capacity(buffer)
    valid = jnp.asarray(valid, bool)
    data = jax.tree.map(
        lambda d, x: d.at[buffer.insert].set(jnp.where(valid, x, d[buffer.insert])),
        buffer.data, item)
    step = valid.astype(jnp.int32)
    return Buffer(data, (buffer.insert + step) % n, jnp.minimum(buffer.size + step, n))


def sample(key: chex.PRNGKey, buffer: Buffer, batch_size: int) -> Any:
    """Uniform sample with replacement from the filled rows. Returns leaves [B, ...].

    Sampling an empty buffer returns row 0 (zeros); callers gate updates on ``buffer.size``.
    """
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda d: d[idx], buffer.data)
