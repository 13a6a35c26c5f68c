"""Checkpoints of a run with orbax: an array pytree plus JSON metadata, saved atomically and
sealed by a digest.

Orbax writes each checkpoint to a temporary directory and renames it when complete, so a process
killed mid-save leaves the previous checkpoint intact. That protects against a half-written
checkpoint, not against one damaged later (a flipped bit, a truncated file, an edited JSON):
orbax would restore such a file and the run would go on from wrong numbers. So ``save`` then
writes ``DIGEST`` (SHA-256 of every file of the checkpoint, names and bytes) into it, last: a
checkpoint without a valid digest is incomplete or damaged, and ``verify`` says which. Callers
``verify`` before they restore (``newest_valid`` walks back to the newest good one).

The array pytree is restored into the structure of a template (e.g. a freshly initialised
``TrainState``), so NamedTuples, flax parameter dicts and optax states come back as they were.

A finished run's learned Qhat is kept apart from the checkpoints, in one small file next to its
results (``save_q`` / ``load_q``, flax's msgpack), so diagnostics and rendered episodes need
neither the run folder nor retraining.
"""

from __future__ import annotations

import hashlib
import json
import os
from typing import Any, Optional

import jax
import numpy as np
import orbax.checkpoint as ocp
from flax import serialization

DIGEST = "mpqjax_digest.json"


def _manager(directory: str, keep: int = 2) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True,
                                           enable_async_checkpointing=False)
    return ocp.CheckpointManager(os.path.abspath(directory), options=options)


def tree_digest(folder: str, exclude: tuple[str, ...] = (DIGEST,)) -> str:
    """SHA-256 over every file under ``folder`` (relative path, size and bytes, sorted)."""
    h = hashlib.sha256()
    for root, dirs, files in os.walk(folder):
        dirs.sort()
        for name in sorted(files):
            path = os.path.join(root, name)
            rel = os.path.relpath(path, folder)
            if rel in exclude:
                continue
            h.update(rel.encode() + b"\0" + str(os.path.getsize(path)).encode() + b"\0")
            with open(path, "rb") as f:
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    h.update(chunk)
    return h.hexdigest()


def _drop_empty(tree: Any) -> Any:
    """``tree`` with zero-size arrays as None (orbax refuses to save them; e.g. a full
    ``mjx.Data`` has ``act`` [0]); a tree without any is unchanged, so is its checkpoint."""
    return jax.tree.map(lambda x: None if getattr(x, "size", 1) == 0 else x, tree)


def _refill_empty(restored: Any, template: Any) -> Any:
    """The zero-size leaves ``_drop_empty`` left out, back from the template (they hold no data)."""
    is_none = lambda x: x is None  # the tree's own None nodes (e.g. in optax states) line up too
    leaves, treedef = jax.tree.flatten(template, is_leaf=is_none)
    got = jax.tree.leaves(restored, is_leaf=is_none)
    return jax.tree.unflatten(treedef, [t if r is None else r for t, r in zip(leaves, got)])


def save(directory: str, step: int, state: Any, metadata: dict, keep: int = 2) -> None:
    """Saves ``state`` (array pytree) and ``metadata`` (JSON-able) as checkpoint ``step``,
    keeping the newest ``keep``; the digest is written last.

    Across processes (``jax.distributed``) every process calls it: orbax writes each process's
    shards of the global arrays, and process 0 the metadata and, once orbax has finalised the
    checkpoint, the digest over every process's files (a shared filesystem)."""
    with _manager(directory, keep) as mngr:
        mngr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(_drop_empty(state)),
                                                meta=ocp.args.JsonSave(metadata)))
        mngr.wait_until_finished()
    if jax.process_index() != 0:  # several processes: each wrote its shards; one digests
        return
    folder = step_dir(directory, step)
    tmp = os.path.join(folder, DIGEST + ".tmp")
    with open(tmp, "w") as f:
        json.dump({"sha256": tree_digest(folder, (DIGEST, DIGEST + ".tmp"))}, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, os.path.join(folder, DIGEST))


def step_dir(directory: str, step: int) -> str:
    return os.path.join(os.path.abspath(directory), str(step))


def steps(directory: str) -> list[int]:
    """Every checkpoint step found in ``directory``, newest first (complete or not)."""
    if not os.path.isdir(directory):
        return []
    return sorted((int(n) for n in os.listdir(directory)
                   if n.isdigit() and os.path.isdir(os.path.join(directory, n))), reverse=True)


def verify(directory: str, step: int) -> Optional[str]:
    """None if checkpoint ``step`` is complete and unchanged, else why not (one phrase)."""
    folder = step_dir(directory, step)
    try:
        with open(os.path.join(folder, DIGEST)) as f:
            want = json.load(f)["sha256"]
    except FileNotFoundError:
        return "it has no digest (incomplete)"
    except (OSError, ValueError, KeyError, TypeError):
        return "its digest file is unreadable"
    if tree_digest(folder, (DIGEST, DIGEST + ".tmp")) != want:
        return "its files do not match its digest (damaged)"
    return None


def newest_valid(directory: str) -> tuple[Optional[int], list[tuple[int, str]]]:
    """(newest step that passes ``verify`` or None, [(step, reason) of newer ones that fail])."""
    failed = []
    for step in steps(directory):
        reason = verify(directory, step)
        if reason is None:
            return step, failed
        failed.append((step, reason))
    return None, failed


def restore_metadata(directory: str, step: Optional[int] = None) -> dict:
    """The JSON metadata of checkpoint ``step`` (default: the newest)."""
    with _manager(directory) as mngr:
        step = mngr.latest_step() if step is None else step
        return mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]


def restore(directory: str, template: Any, step: Optional[int] = None) -> tuple[Any, dict]:
    """(state shaped like ``template``, metadata) of checkpoint ``step`` (default: the newest)."""
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, _drop_empty(template))
    with _manager(directory) as mngr:
        step = mngr.latest_step() if step is None else step
        out = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract),
                                                         meta=ocp.args.JsonRestore()))
    return _refill_empty(out["state"], template), out["meta"]


def save_q(path: str, params: Any, hidden, rows: list[dict], obs_stats: Any = None, *,
           ensemble: int = 1, error_params: Any = None, ready: Any = None,
           q_range: Any = None) -> None:
    """Writes the learned Qhat of N trajectories to ``path`` (flax msgpack, NumPy leaves).

    params: ``QNetwork`` parameters (``QEnsemble``'s with ``ensemble`` > 1) with a leading axis
    [N, ...]; hidden: the network's widths; rows: N JSON-able dicts naming each trajectory (grid
    point, seed); obs_stats: Brax's running statistics [N, O] when Q's input was normalised (only
    their mean and std are kept, all that ``running_statistics.normalize`` reads), else None.
    With the adaptive λ, error_params: the error network's parameters [N, ...] and ready [N]
    (whether the rule had started), what the planner's λ is computed from. With ``clip_q``,
    q_range [N, 2]: the (lowest, highest) target the planner clipped Qhat to.
    """
    tree = {"params": jax.tree.map(np.asarray, jax.device_get(params)),
            "hidden": [int(w) for w in hidden], "rows": list(rows)}
    if ensemble != 1:  # (a single network's file stays as it was before ensembles)
        tree["ensemble"] = int(ensemble)
    if obs_stats is not None:
        tree["obs_mean"] = np.asarray(obs_stats.mean)
        tree["obs_std"] = np.asarray(obs_stats.std)
    if error_params is not None:
        tree["error_params"] = jax.tree.map(np.asarray, jax.device_get(error_params))
        tree["ready"] = np.asarray(ready, bool)
    if q_range is not None:
        tree["q_range"] = np.asarray(q_range)
    data = serialization.msgpack_serialize(tree)
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_q(path: str) -> dict:
    """``save_q``'s file: params ([N, ...] NumPy), hidden, rows, ensemble (1 in files from before
    it was kept), obs_mean, obs_std ([N, O]) or None, error_params and ready or None.
    Trajectory i's Qhat(obs, action) is ``QNetwork(hidden).apply(jax.tree.map(lambda x: x[i],
    params), x, action)`` (the mean over ``QEnsemble(hidden, ensemble)``'s heads with ensemble
    > 1) with ``x = (obs - obs_mean[i]) / obs_std[i]`` where those are set, else ``x = obs``;
    ``train.Trainer.q_fn`` builds the planner's from them (``experiments/harness/saved.py``)."""
    with open(path, "rb") as f:
        tree = serialization.msgpack_restore(f.read())
    return {"params": tree["params"], "hidden": tuple(tree["hidden"]), "rows": tree["rows"],
            "ensemble": int(tree.get("ensemble", 1)),
            "obs_mean": tree.get("obs_mean"), "obs_std": tree.get("obs_std"),
            "error_params": tree.get("error_params"), "ready": tree.get("ready"),
            "q_range": tree.get("q_range")}
