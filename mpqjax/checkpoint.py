"""Checkpoints of a run with orbax: an array pytree plus JSON metadata, saved atomically.

Orbax writes each checkpoint to a temporary directory and renames it when complete, so a process
killed mid-save leaves the previous checkpoint intact; ``restore`` only ever sees finished ones.
The array pytree is restored into the structure of a template (e.g. a freshly initialised
``TrainState``), so NamedTuples, flax parameter dicts and optax states come back as they were.
"""

from __future__ import annotations

import os
from typing import Any, Optional

import jax
import orbax.checkpoint as ocp


def _manager(directory: str, keep: int = 2) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True,
                                           enable_async_checkpointing=False)
    return ocp.CheckpointManager(os.path.abspath(directory), options=options)


def save(directory: str, step: int, state: Any, metadata: dict) -> None:
    """Saves ``state`` (array pytree) and ``metadata`` (JSON-able) as checkpoint ``step``."""
    with _manager(directory) as mngr:
        mngr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                                meta=ocp.args.JsonSave(metadata)))
        mngr.wait_until_finished()


def latest_step(directory: str) -> Optional[int]:
    """The newest complete checkpoint's step, or None."""
    if not os.path.isdir(directory):
        return None
    with _manager(directory) as mngr:
        return mngr.latest_step()


def restore_metadata(directory: str, step: Optional[int] = None) -> dict:
    """The JSON metadata of checkpoint ``step`` (default: the newest)."""
    with _manager(directory) as mngr:
        step = mngr.latest_step() if step is None else step
        return mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]


def restore(directory: str, template: Any, step: Optional[int] = None) -> tuple[Any, dict]:
    """(state shaped like ``template``, metadata) of checkpoint ``step`` (default: the newest)."""
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, template)
    with _manager(directory) as mngr:
        step = mngr.latest_step() if step is None else step
        out = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract),
                                                         meta=ocp.args.JsonRestore()))
    return out["state"], out["meta"]
