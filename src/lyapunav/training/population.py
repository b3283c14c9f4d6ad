"""Pytrees of a population: every leaf of a population's state has one leading axis, an agent
per seed (``jax.vmap`` over the agents of one compiled program)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike


def member(tree: Any, index: int) -> Any:
    """One agent of a population's pytree (sliced where the leaves lie, on the device)."""
    return jax.tree_util.tree_map(lambda leaf: leaf[index], tree)


def stacked(tree: Any, size: int) -> Any:
    """``size`` copies of one agent's pytree along a new leading axis."""
    return jax.tree_util.tree_map(
        lambda leaf: jnp.broadcast_to(leaf, (size, *jnp.shape(leaf))), tree
    )


def tree_where(condition: ArrayLike, new: Any, old: Any) -> Any:
    """``new`` where ``condition`` holds, else ``old``, leaf by leaf (the condition broadcast)."""
    return jax.tree_util.tree_map(lambda a, b: jnp.where(condition, a, b), new, old)


def with_member(tree: Any, index: int, new: Any) -> Any:
    """A population's pytree with agent ``index`` replaced by ``new`` (one agent's pytree)."""
    return jax.tree_util.tree_map(lambda leaf, value: leaf.at[index].set(value), tree, new)
