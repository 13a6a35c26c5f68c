"""C MuJoCo as a pure JAX function: whole batches of rollouts in one host callback.

MJX-JAX on a CPU pays several times C MuJoCo's cost for contact-rich scenes (measured by
``benchmarks/``; docs/performance.md). On a CPU a task can instead step C MuJoCo from inside
the same jitted, scanned program: ``CPhysics.rollout`` is a ``jax.pure_callback`` that runs
``mujoco.rollout.Rollout`` (a C++ thread pool kept alive for the life of the object) on every
row of the batch at once. Under ``vmap`` (particles, seeds, validation episodes, a bias grid)
it stays **one** host call: the callback uses ``vmap_method="expand_dims"``, so each ``vmap``
level adds a leading axis (of size 1 for the arguments it does not batch) and the callback
broadcasts them itself.

The models stay traced: the task names the ``mjx.Model`` fields its bias may change (masses,
inertias, frictions); their values travel into the callback with the states, and each distinct
set of values gets its own ``MjModel`` copy (cached by the values' bytes, so a bias sweep of G
points keeps G + 1 copies). Everything else of the ``MjModel`` is the nominal model's.

Semantics, per row: set (qpos, qvel) and the solver's warm start (zero unless given), then T
control steps of ``substeps`` ``mj_step`` calls each with ``ctrl[t]`` (and ``mocap_pos[t]``)
held; return (qpos, qvel) after each control step, and the model's sensors (if it has any) at each of those states: a task can
read, e.g., a site's position from C MuJoCo's own kinematics instead of recomputing it in JAX.
``mj_step`` evaluates sensors at the state it starts from, so the sensors of the state after the
last control step come from one extra physics step whose result is dropped
(``sensors_at="state"``); ``sensors_at="step"`` returns them as ``mj_step`` (and ``mjx.step``)
leave them instead: those of the state each control step's last substep started from, with that
step's ctrl, and no extra step.
C MuJoCo computes in float64; inputs are float32 from JAX and outputs are rounded back to float32.
The constraint solver's warm start carries over between the steps of one call (as C MuJoCo
stepping does) and starts at the given one (zero by default, which is also what our MJX tasks do
at every control step) in each call; so a T-step call and T one-step calls agree exactly without
contacts and to the solver's tolerance with them.

A row whose inputs are not all finite is not simulated: its outputs are NaN (C MuJoCo would
silently reset such a state to ``qpos0`` and warn), which the planner and the training loop treat
exactly as they treat a diverged MJX rollout.
"""

from __future__ import annotations

import collections
import copy
import functools
import os
import threading
from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

_S = mujoco.mjtState
_FULL = int(_S.mjSTATE_FULLPHYSICS)


def _offset(model: mujoco.MjModel, spec: int, component: int) -> int:
    """Start of ``component`` inside a state vector of ``spec`` (components are laid out in the
    order of their bits, mj_getState's order)."""
    return mujoco.mj_stateSize(model, spec & (component - 1))


def default_threads() -> int:
    """The C thread pool's size: the CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


class CPhysics:
    """Batched C MuJoCo rollouts of one model family, callable from traced JAX code.

    Args:
      mj_model: the nominal ``MjModel`` (copied; the caller's is never modified). It may carry
        sensors that the MJX model lacks (e.g. a framepos of a site): the model must otherwise be
        the MJX model's, so that both backends simulate the same system.
      fields: names of ``MjModel``/``mjx.Model`` fields that the traced model may change (they are
        passed into every call and written into the C model copies).
      substeps: ``mj_step`` calls per control step (ctrl and mocap held).
      nthread: size of C MuJoCo's thread pool (default: the CPUs this process may use).
      cache_size: distinct field values kept as ``MjModel`` copies (least recently used dropped).
      sensors_at: "state" (the sensors of each returned state) or "step" (as ``mj_step`` leaves
        them after each control step: of the state its last substep started from).
    """

    def __init__(self, mj_model: mujoco.MjModel, fields: Sequence[str], substeps: int = 1,
                 nthread: Optional[int] = None, cache_size: int = 256, sensors_at: str = "state"):
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        if sensors_at not in ("state", "step"):
            raise ValueError(f"sensors_at must be 'state' or 'step', got {sensors_at!r}")
        self.sensors_at = sensors_at
        self.mj_model = copy.copy(mj_model)
        self.fields = tuple(fields)
        self.substeps = int(substeps)
        self.nthread = default_threads() if nthread is None else int(nthread)
        self.cache_size = cache_size
        m = self.mj_model
        self.nq, self.nv, self.nu, self.nmocap = m.nq, m.nv, m.nu, m.nmocap
        self.nsensordata = m.nsensordata
        self._shapes = {f: np.shape(getattr(m, f)) for f in self.fields}
        self._sizes = {f: int(np.prod(s)) for f, s in self._shapes.items()}
        self._nstate = mujoco.mj_stateSize(m, _FULL)
        self._qpos_at = _offset(m, _FULL, int(_S.mjSTATE_QPOS))
        self._qvel_at = _offset(m, _FULL, int(_S.mjSTATE_QVEL))
        self._spec = int(_S.mjSTATE_CTRL) | (int(_S.mjSTATE_MOCAP_POS) if self.nmocap else 0)
        self._ctrl_at = _offset(m, self._spec, int(_S.mjSTATE_CTRL))
        self._mocap_at = _offset(m, self._spec, int(_S.mjSTATE_MOCAP_POS))
        self._ncontrol = mujoco.mj_stateSize(m, self._spec)
        # The initial state of every row: the model's full physics state at qpos0, then
        # overwritten with each row's (qpos, qvel); time 0, no actuator activations.
        d = mujoco.MjData(m)
        self._state0 = np.empty(self._nstate)
        mujoco.mj_getState(m, d, self._state0, _FULL)
        self._mocap0 = np.asarray(d.mocap_pos, np.float64).copy()
        self._pool: Optional[mj_rollout.Rollout] = None
        self._datas: list = []
        self._models: collections.OrderedDict = collections.OrderedDict()
        self._lock = threading.Lock()  # one pool, possibly called from several XLA threads
        self.calls = 0  # host calls made (benchmarks and tests count them)

    def __hash__(self):
        return id(self)

    def __eq__(self, other):
        return self is other

    def __getstate__(self):  # the pool and the C model copies are per process
        raise TypeError("CPhysics holds a C thread pool; build a new one in each process")

    # ---------------------------------------------------------------- traced side
    def rollout(self, fields: dict, qpos: jax.Array, qvel: jax.Array, ctrl: jax.Array,
                mocap_pos: Optional[jax.Array] = None, warmstart: Optional[jax.Array] = None
                ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """T control steps of C MuJoCo from (qpos, qvel) on the model with ``fields``.

        Args:
          fields: {name: traced value} for every name in ``self.fields`` (e.g. from the task's
            ``mjx.Model``), the shapes of the ``MjModel`` fields.
          qpos: [nq], qvel: [nv] initial state.
          ctrl: [T, nu] controls of each control step.
          mocap_pos: [T, nmocap, 3] mocap body positions of each step (models with mocap bodies;
            None keeps the model's).
          warmstart: [nv] the constraint solver's first guess of the first step's acceleration
            (``qacc_warmstart``; None: zero).
        Returns:
          qpos [T, nq], qvel [T, nv] after each control step and the sensors [T, nsensordata]
          there (``sensors_at``) (float32; NaN for a row whose inputs were not finite).
        Works under ``vmap`` (one host call for the whole batch) and ``jit``; not differentiable.
        """
        if set(fields) != set(self.fields):
            raise ValueError(f"fields must be exactly {self.fields}, got {tuple(fields)}")
        steps = ctrl.shape[-2]
        if ctrl.shape[-1] != self.nu or qpos.shape[-1] != self.nq or qvel.shape[-1] != self.nv:
            raise ValueError(f"expected qpos [{self.nq}], qvel [{self.nv}], ctrl [T, {self.nu}], "
                             f"got {qpos.shape}, {qvel.shape}, {ctrl.shape}")
        f32 = jnp.float32
        flat = jnp.concatenate([jnp.ravel(jnp.asarray(fields[f], f32)) for f in self.fields]) \
            if self.fields else jnp.zeros((0,), f32)
        if mocap_pos is None:
            mocap_pos = jnp.broadcast_to(jnp.asarray(self._mocap0, f32), (steps, self.nmocap, 3))
        if warmstart is None:
            warmstart = jnp.zeros((self.nv,), f32)
        # Two inputs and one output, not six and three: JAX's host-call layer pays per array
        # (docs/performance.md), and the fields keep their own, smaller batch (the model cache
        # is keyed on it) while everything per row travels packed in one vector.
        row = jnp.concatenate([jnp.ravel(jnp.asarray(x, f32)) for x in
                               (qpos, qvel, warmstart, ctrl, mocap_pos)])
        n = self.nq + self.nv + self.nsensordata
        out = jax.pure_callback(functools.partial(self._host, steps=steps),
                                jax.ShapeDtypeStruct((steps, n), f32), flat, row,
                                vmap_method="expand_dims")
        return (out[..., :self.nq], out[..., self.nq:self.nq + self.nv],
                out[..., self.nq + self.nv:])

    # ------------------------------------------------------------------ host side
    def _model_for(self, values: np.ndarray) -> mujoco.MjModel:
        key = values.tobytes()
        m = self._models.get(key)
        if m is not None:
            self._models.move_to_end(key)
            return m
        m = copy.copy(self.mj_model)
        at = 0
        for f in self.fields:
            n = self._sizes[f]
            getattr(m, f)[...] = values[at:at + n].reshape(self._shapes[f])
            at += n
        self._models[key] = m
        if len(self._models) > self.cache_size:
            self._models.popitem(last=False)
        return m

    def _host(self, flat, row, steps):
        """The callback: numpy arrays with leading batch axes (size 1 where not batched): the
        fields [..., F] and each row's packed (qpos, qvel, warm start, ctrl [T, nu], mocap
        [T, nmocap, 3]) [..., R]; T = ``steps``. Returns [..., T, nq + nv + nsensordata]."""
        flat, row = np.asarray(flat), np.asarray(row)
        batch = np.broadcast_shapes(flat.shape[:-1], row.shape[:-1])
        rows = int(np.prod(batch))
        nq, nv, nu = self.nq, self.nv, self.nu
        packed = np.broadcast_to(row, batch + row.shape[-1:]).reshape(rows, row.shape[-1])
        q, v, w = packed[:, :nq], packed[:, nq:nq + nv], packed[:, nq + nv:nq + 2 * nv]
        c = packed[:, nq + 2 * nv:nq + 2 * nv + steps * nu].reshape(rows, steps, nu)
        mo = packed[:, nq + 2 * nv + steps * nu:].reshape(rows, steps, 3 * self.nmocap)

        # One C model per distinct field values, found on the fields' own (small) batch.
        f_batch = flat.shape[:-1]
        f_rows = flat.reshape(int(np.prod(f_batch)), flat.shape[-1])
        which = np.broadcast_to(np.arange(len(f_rows)).reshape(f_batch), batch).reshape(-1)
        finite = np.isfinite(packed).all(-1) & np.isfinite(f_rows).all(-1)[which]
        out = np.full((rows, steps, nq + nv + self.nsensordata), np.nan, np.float32)
        ok = np.flatnonzero(finite)
        self.calls += 1
        if ok.size:
            with self._lock:
                per_row = [self._model_for(f_rows[i]) for i in range(len(f_rows))]
                # one model for every row where it is (the wrapper then checks it once)
                models = (per_row[0] if len(per_row) == 1
                          else [per_row[i] for i in which[ok]])
                state, sensors = self._simulate(models, q[ok], v[ok], c[ok], mo[ok], w[ok])
            n = self.substeps
            after = state[:, n - 1:steps * n:n]
            out[ok, :, :nq] = after[..., self._qpos_at:self._qpos_at + nq]
            out[ok, :, nq:nq + nv] = after[..., self._qvel_at:self._qvel_at + nv]
            if self.nsensordata:  # mj_step evaluates them at the state it starts from
                out[ok, :, nq + nv:] = (sensors[:, n::n] if self.sensors_at == "state"
                                        else sensors[:, n - 1:steps * n:n])
        return out.reshape(batch + out.shape[1:])

    def _simulate(self, models, q, v, c, mocap, warm) -> tuple[np.ndarray, np.ndarray]:
        """state [rows, T * substeps (+ 1 with sensors), nstate] and sensordata of C MuJoCo's
        thread pool."""
        rows, steps = c.shape[0], c.shape[1]
        if self._pool is None:
            self._pool = mj_rollout.Rollout(nthread=self.nthread)
            self._datas = [mujoco.MjData(self.mj_model) for _ in range(max(1, self.nthread))]
        init = np.tile(self._state0, (rows, 1))
        init[:, self._qpos_at:self._qpos_at + self.nq] = q
        init[:, self._qvel_at:self._qvel_at + self.nv] = v
        control = np.empty((rows, steps, self._ncontrol))
        control[:, :, self._ctrl_at:self._ctrl_at + self.nu] = c
        if self.nmocap:
            control[:, :, self._mocap_at:self._mocap_at + 3 * self.nmocap] = mocap
        if self.substeps > 1:
            control = np.repeat(control, self.substeps, axis=1)
        if self.nsensordata and self.sensors_at == "state":  # one more: the last state's
            control = np.concatenate([control, control[:, -1:]], axis=1)
        return self._pool.rollout(
            models, self._datas, init, control, control_spec=self._spec,
            initial_warmstart=np.asarray(warm, np.float64))

    def close(self) -> None:
        """Stops the thread pool (a later call starts a new one)."""
        with self._lock:
            if self._pool is not None:
                self._pool.close()
            self._pool = None


def model_fields(model, names: Sequence[str]) -> dict:
    """{name: model.name} of an ``mjx.Model`` (traced values for ``CPhysics.rollout``)."""
    return {n: getattr(model, n) for n in names}
