"""Any MuJoCo Playground env as an mpqjax task: ``mpqjax.envs.make("playground:CartpoleSwingup")``.

Needs the optional extra (``pip install ".[playground]"``: the ``playground`` 0.2.x line). The
Playground env's own model is the true world; the biased model is that model with traced fields
scaled by (1 + b) (default: every body's mass and inertia, with the subtree masses that MJX
precomputes from them, like our cartpole). Cost = -reward, the env's observation, its episode
length, its action bounds (the actuators' control range; Playground writes the action into
``ctrl``). Physics: MJX with ``impl="jax"`` (Playground 0.2 defaults to Warp, which needs a GPU),
or C MuJoCo (``physics="c"``; the default on a CPU for envs whose geoms can touch, where MJX's
collision and constraint solve cost most).

MJX under a Playground env: every dm_control env steps its physics with one function,
``mjx_env.step(model, data, action, n_substeps)``, a ``lax.scan`` of ``mjx.step``. The adapter
swaps it (``stepped_by``) for ``mjx_substeps``, the same scan over the tasks' own MJX step
(``base.mjx_step``), so that on XLA:CPU its small linear algebra is elementwise arithmetic
(``mpqjax.small_linalg``, whose rewrite does not enter a scan's body from outside): the training
step 0.63-0.76x the time on the contact-free tasks (docs/performance.md); with
``MPQJAX_SMALL_LINALG=0`` the step is Playground's own to the bit.

C MuJoCo under a Playground env: every dm_control env steps its physics with the same function,
``mjx_env.step(model, data, action, n_substeps)``, and then computes its reward and observation
from the ``mjx.Data`` that returns. ``stepped_by`` swaps that function (while the env's ``step``
or ``reset`` is traced) for one that steps C MuJoCo (``mpqjax.c_physics``) from the data's
(qpos, qvel) and solver warm start, with the action as ctrl and the data's mocap positions held,
and returns the data ``mjx.step`` would have left: qpos and qvel after the last substep; the
sensors, the body, geom and site poses and the subtree centres of mass of the state that
substep started from (C's sensors; ``mjx.kinematics`` and ``mjx.com_pos`` for the rest, the
cheap part of a forward pass); time advanced; the last substep's acceleration as the next warm
start. Fields an env might read beyond those (contacts, forces, accelerations) are not
recomputed: ``tests/test_playground.py`` checks the listed envs' reward, observation and
sensors against their MJX envs from the same states. The planner's whole horizon is one C call,
as for our own tasks (``rollout``); its states keep their start's poses.

Stepping on another ``mjx.Model``: a Playground env has no argument for the model; ``step`` and
``reset`` read ``self.mjx_model`` (the member ``_mjx_model``). ``on_model`` swaps that member for
the duration of one call, which is how Playground's own domain randomisation wrapper
(``mujoco_playground._src.wrapper.BraxDomainRandomizationVmapWrapper``) runs an env on traced,
per-world models. Under ``jit`` / ``vmap`` the swap happens while tracing, so the traced (biased)
model is the one the compiled step uses (tests/test_playground.py checks it against
``mujoco.mj_step`` on a host-modified ``MjModel``).
"""

from __future__ import annotations

import contextlib
from typing import Any

import chex
import jax
import jax.numpy as jnp
import numpy as np

from mpqjax import small_linalg
from mpqjax.envs import base
from mpqjax.envs.base import Env, TaskDefaults, level_barriers

PREFIX = "playground:"
BIASED_FIELDS = ("body_mass", "body_inertia", "body_subtreemass")


def available() -> bool:
    """Whether the optional ``playground`` package is installed."""
    import importlib.util
    return importlib.util.find_spec("mujoco_playground") is not None


def env_names() -> list[str]:
    """Every env name Playground registers (empty without the extra)."""
    if not available():
        return []
    from mujoco_playground import registry
    return sorted(registry.ALL_ENVS)


def _reacher_on_this_mujoco() -> None:
    """Playground 0.2.0 builds its reachers with ``MjSpec.find_body`` unless
    ``mujoco.__version__ >= "3.3.0"``, a comparison of strings, false for "3.17.0"; MuJoCo 3.17
    has only ``MjSpec.body``. Its model builder is swapped, in Playground's reacher module only,
    for the same three steps with ``body`` (the target's size set on its first geom, then
    compile), where this MuJoCo lacks ``find_body``."""
    import mujoco
    from mujoco_playground._src.dm_control_suite import reacher
    if hasattr(mujoco.MjSpec, "find_body") or getattr(reacher, "_mpqjax_fixed", False):
        return

    def make_model(xml_path, target_size, assets):
        spec = mujoco.MjSpec.from_string(xml_path.read_text(), assets)
        spec.body("target").first_geom().size[0] = target_size
        return spec.compile()

    reacher._make_model = make_model
    reacher._mpqjax_fixed = True


def ball_touch_distances(mj_model: Any) -> Any:
    """For ball in cup with the cup at rest (qpos 0, where dm_control draws the ball), a function
    xz [2] (the ball's slide joints) -> [G] the distance from the ball's surface to each geom it
    can collide with, less their margin: MuJoCo makes a contact where this is below 0, so the
    ball touches something (dm_control's ``ncon > 0``) where any is. Closed form for the
    model's geom types, the cup's capsules (distance to their segment less both radii) and the
    ground plane (height above it less the radius), from the geoms' poses of one C forward pass:
    cheaper to trace than an MJX collision pass (tests/test_playground.py checks it against C
    MuJoCo's ``ncon`` on random draws)."""
    import mujoco
    m = mj_model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    ball_body, ball = m.body("ball").id, m.geom("ball").id
    radius = m.geom_size[ball, 0]
    centre0 = d.geom_xpos[ball].astype(np.float32)  # at qpos0, where the slide joints are 0
    seg_a, seg_b, seg_r, planes = [], [], [], []
    for g in range(m.ngeom):
        if m.geom_bodyid[g] == ball_body or not (
                m.geom_contype[g] & m.geom_conaffinity[ball]
                or m.geom_contype[ball] & m.geom_conaffinity[g]):
            continue
        pos, axis = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3)[:, 2]
        margin = max(m.geom_margin[g], m.geom_margin[ball])
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            half = m.geom_size[g, 1]
            seg_a.append(pos - half * axis)
            seg_b.append(pos + half * axis)
            seg_r.append(m.geom_size[g, 0] + radius + margin)
        elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
            planes.append((pos, axis, radius + margin))
        else:  # ball in cup's model has no other kind the ball can touch
            raise ValueError(f"ball in cup: geom {m.geom(g).name!r} the ball can touch is "
                             f"neither a capsule nor a plane; this model is not dm_control's")
    seg_a, seg_b, seg_r = (np.array(x, np.float32) for x in (seg_a, seg_b, seg_r))
    p_pos, p_normal, p_r = (np.array(x, np.float32) for x in zip(*planes))

    def distances(xz):
        c = centre0 + jnp.stack([xz[0], jnp.zeros_like(xz[0]), xz[1]])
        ab = seg_b - seg_a
        t = jnp.clip(jnp.sum((c - seg_a) * ab, -1) / jnp.sum(ab * ab, -1), 0.0, 1.0)
        to_segment = jnp.linalg.norm(c - (seg_a + t[:, None] * ab), axis=-1) - seg_r
        to_plane = jnp.sum((c - p_pos) * p_normal, -1) - p_r
        return jnp.concatenate([to_segment, to_plane])
    return distances


def dm_control_ball_start(pg_env: Any, model: Any, key: chex.PRNGKey, state: Any) -> Any:
    """dm_control's start for ball in cup (``ball_in_cup.BallInCup.initialize_episode``), which
    Playground 0.2's ``BallInCup.reset`` drops: there every episode starts at the model's default,
    the ball hanging 0.4 m under the cup at rest, whatever the key. dm_control draws the ball's
    slide joints from U(-0.2, 0.2) (x) and U(0.2, 0.5) (z, above its body's 0.2 m: 0.4 to 0.7 m
    up, the cup's rim at 0.6 m and its floor at 0.5 m), again while the ball touches anything
    (``ncon > 0`` after a forward pass); TD-MPC2's, DreamerV3's and SAC's published curves start
    there. Here the same draw, redrawn in a ``while_loop`` while ``ball_touch_distances`` has one
    below 0 (about 1 draw in 6), then one MJX forward pass at the start. ``state`` is
    Playground's reset; returns it with the drawn start's data and observation (qpos, qvel)."""
    mjx = base.import_mjx()
    m = pg_env.mj_model
    adr = np.asarray(m.jnt_qposadr[[m.joint("ball_x").id, m.joint("ball_z").id]])
    touch = ball_touch_distances(m)  # one C forward pass, once per trace of the reset
    low, high = jnp.array([-0.2, 0.2]), jnp.array([0.2, 0.5])

    def draw(carry):
        key, k = jax.random.split(carry[0])
        xz = jax.random.uniform(k, (2,), minval=low, maxval=high)
        return key, xz, jnp.any(touch(xz) < 0)

    _, xz, _ = jax.lax.while_loop(lambda c: c[2], draw, draw((key, low, True)))
    data = mjx.forward(model, state.data.replace(qpos=state.data.qpos.at[adr].set(xz)))
    return state.replace(data=data, obs=pg_env.unwrapped._get_obs(data, state.info))


# Where Playground's reset differs from dm_control's, whose starts the published numbers come
# from: env name -> (Playground env, model, key, Playground's reset state) -> dm_control's start
DM_CONTROL_STARTS = {"BallInCup": dm_control_ball_start}


def mjx_substeps(model: Any, data: Any, action: jax.Array, n_substeps: int = 1) -> Any:
    """``mjx_env.step`` (Playground's physics: ``n_substeps`` MJX steps with ctrl = action) as
    the tasks' own MJX steps (``base.physics_steps`` of ``base.mjx_step``): on XLA:CPU their
    small dots, Cholesky and triangular solves as elementwise arithmetic
    (``mpqjax.small_linalg``; the same states to float rounding, no LAPACK call per particle),
    chosen at trace time. Playground's own calls ``mjx.step``
    inside a ``scan``, whose body the rewrite of the whole env step does not enter."""
    return base.physics_steps(model, data.replace(ctrl=action), n_substeps)


@contextlib.contextmanager
def stepped_by(physics: Any):
    """Within the block, Playground's envs step their physics with ``physics`` (the signature of
    ``mujoco_playground._src.mjx_env.step``: (model, data, action, n_substeps) -> data)."""
    from mujoco_playground._src import mjx_env
    old = mjx_env.step
    mjx_env.step = physics
    try:
        yield
    finally:
        mjx_env.step = old


def has_contacts(mj_model: Any) -> bool:
    """Whether any two geoms of the model can collide (MJX allocates contacts for them)."""
    return base.make_data(mj_model)._impl.contact.dist.shape[0] > 0


@contextlib.contextmanager
def on_model(pg_env: Any, model: Any):
    """Within the block, ``pg_env`` (a Playground ``MjxEnv``) steps and resets on ``model``."""
    env = pg_env.unwrapped
    old = env._mjx_model
    env._mjx_model = model
    try:
        yield pg_env
    finally:
        env._mjx_model = old


class PlaygroundTask(Env):
    """A registered Playground env (by name) as an mpqjax ``Env``, on MJX or C MuJoCo.

    The state is Playground's ``State`` (data, obs, reward, done, metrics, info); ``done`` is not
    used (episodes last ``episode_length`` steps, as in the env's own training loops).
    ``dm_control_starts``: reset to dm_control's start distribution where Playground's reset
    differs from it (``DM_CONTROL_STARTS``: ball in cup); False keeps Playground's reset.
    """

    cost_scale = 1.0  # dm_control rewards are in [0, 1] per step; the first ones are near 0

    def __init__(self, env_name: str, physics: str = "mjx", fields: tuple = BIASED_FIELDS,
                 config_overrides: dict | None = None, dm_control_starts: bool = True):
        if not available():
            raise ImportError("Playground tasks need the optional extra: pip install "
                              "'mpqjax[playground]' (or pip install \".[playground]\" in a clone)")
        base.import_mjx()  # our MJX patch first (deep kinematic trees on XLA CPU)
        from mujoco_playground import registry
        if env_name not in registry.ALL_ENVS:
            raise KeyError(f"unknown Playground env {env_name!r}")
        if env_name.startswith("Reacher"):
            _reacher_on_this_mujoco()
        overrides = dict({"impl": "jax"}, **(config_overrides or {}))
        self._pg = registry.load(env_name, config_overrides=overrides)
        # on this process's device (Playground, like MJX, puts it on jax.devices()[0]); without
        # the textures' pixels, a static NumPy field of the mjx.Model (the dm_control skybox:
        # 11.8 MB) that JAX would hash at every flatten: 15 ms each call and trace
        self._pg.unwrapped._mjx_model = base.put_model(self._pg.mj_model).replace(
            tex_data=np.zeros(0, np.uint8))
        self.mj_model = self._pg.mj_model
        self._traces: dict = {}  # _kept's
        self.name = PREFIX + env_name
        self.fields = tuple(fields)
        # dm_control's start distribution where Playground's reset lacks it (DM_CONTROL_STARTS)
        self._start = DM_CONTROL_STARTS.get(env_name) if dm_control_starts else None
        # Playground's observation_size traces a reset; this one trace serves it and the
        # state's size (the memory check), where each costs seconds for an MJX forward pass
        self.state_struct = jax.eval_shape(self._pg.reset, jax.random.PRNGKey(0))
        obs = self.state_struct.obs
        if not hasattr(obs, "shape"):
            raise ValueError(f"{env_name}: only flat observations are supported, got "
                             f"{jax.tree.map(lambda x: x.shape, obs)}")
        self.obs_dim = int(obs.shape[-1])
        self.action_dim = int(self._pg.action_size)
        cfg = self._pg._config
        repeat = int(cfg.get("action_repeat", 1))
        self.episode_length = int(cfg.episode_length) // repeat
        m = self.mj_model
        limited = m.actuator_ctrllimited.astype(bool)
        self.action_low = np.where(limited, m.actuator_ctrlrange[:, 0], -1.0).astype(np.float32)
        self.action_high = np.where(limited, m.actuator_ctrlrange[:, 1], 1.0).astype(np.float32)
        self.substeps = int(self._pg.n_substeps)
        self.c_fields = self.fields
        # C MuJoCo where geoms can touch (a contact-free MJX step is as cheap as C's on a CPU),
        # but the acrobot's, whose swing never makes its possible contacts, plans faster in
        # MJX (results/benchmarks/task_step-playground.json)
        self.cpu_physics = ("c" if has_contacts(m) and not env_name.startswith("Acrobot")
                            else "mjx")
        if physics == "c" and m.na:
            raise ValueError(f"{env_name}: C physics keeps no actuator activations "
                             f"(this model has {m.na}); use physics='mjx'")
        from mpqjax import ppo
        ppo_budget = ppo.PRESET_BUDGETS["playground"]
        # MPPI and learning settings as for our cartpole (the paper's); the episode is the env's
        self.defaults = TaskDefaults(
            horizon=32, particles=60, variance=0.45, temperature=0.1,
            filter_coeffs=(1.0, 0.0, 0.0), step_size=1.0, discount=0.99,
            buffer_size=1500, batch_size=64, bias=-0.5, lambda_0=1.0, lambda_final=0.75,
            total_steps=100_000, eval_every=5000, eval_episodes=10,
            # Playground's tuned PPO and its budget (60.9M steps, validated every 2 iterations)
            ppo_steps=ppo_budget[0], ppo_eval_every=ppo_budget[1], ppo_preset="playground",
            bias_meaning="the planner's body masses and inertias x (1 + b)")
        # every substep's state comes back: the data mjx.step leaves is posed at the state the
        # last substep started from, and its sensors are those of that state (sensors_at)
        self._init_physics(physics, self.mj_model, substeps=1, sensors_at="step")

    @property
    def playground_env(self) -> Any:
        """The wrapped Playground env (its true model)."""
        return self._pg

    def nominal_model(self) -> Any:
        return self._pg.unwrapped._mjx_model

    def make_models(self, nominal: Any, bias: chex.Numeric) -> tuple[Any, Any]:
        scale = 1.0 + jnp.asarray(bias, jnp.float32)
        biased = nominal.tree_replace({f: getattr(nominal, f) * scale for f in self.fields})
        return nominal, biased

    def _physics(self) -> contextlib.AbstractContextManager:
        """What Playground steps its physics with: the tasks' MJX step, or C MuJoCo."""
        return stepped_by(mjx_substeps if self._c is None else self._c_step)

    def reset(self, key: chex.PRNGKey, model: Any) -> Any:
        return self._kept("reset", self._reset_fn)(key, model)

    def step(self, model: Any, state: Any, action: jax.Array) -> tuple[Any, jax.Array]:
        return self._kept("step", self._step_fn)(model, state, action)

    def _kept(self, name: str, fn: Any) -> Any:
        """``fn`` traced once per argument types in a program (``base.traced_once``: every
        rollout, planner and validation steps the task) and per ``small_linalg`` choice, which
        is read at trace time (benchmarks trace both)."""
        key = (name, small_linalg.enabled())
        if key not in self._traces:
            # a new function object per key: jit's trace cache would take two equal bound
            # methods for one function and give the second choice the first one's trace
            self._traces[key] = base.traced_once(lambda *args: fn(*args))
        return self._traces[key]

    def _reset_fn(self, key: chex.PRNGKey, model: Any) -> Any:
        with on_model(self._pg, model) as env, level_barriers(), self._physics():
            if self._start is None:
                return env.reset(key)
            k_env, k_start = jax.random.split(key)
            return self._start(env, model, k_start, env.reset(k_env))

    def _step_fn(self, model: Any, state: Any, action: jax.Array) -> tuple[Any, jax.Array]:
        action = jnp.clip(action, self.action_low, self.action_high)
        # Playground's deep trees (walker, cheetah) get the barriers in what it computes itself
        with on_model(self._pg, model) as env, level_barriers(), self._physics():
            nxt = env.step(state, action)
        return nxt, -nxt.reward

    # ------------------------------------------------------------ C MuJoCo under Playground
    def _c_run(self, model: Any, data: Any, ctrl: jax.Array):
        """C MuJoCo from ``data``'s state and its solver warm start, one substep per row of
        ctrl [N, nu], mocap positions held -> (qpos [N + 1, nq], qvel [N + 1, nv] from the
        start, sensors [N, ns] as each substep's mj_step leaves them)."""
        from mpqjax.c_physics import model_fields
        n = ctrl.shape[0]
        mocap = (None if not self._c.nmocap
                 else jnp.broadcast_to(data.mocap_pos, (n,) + data.mocap_pos.shape))
        q, v, s = self._c.rollout(model_fields(model, self.c_fields), data.qpos, data.qvel,
                                  ctrl, mocap, warmstart=data.qacc_warmstart)
        return (jnp.concatenate([data.qpos[None], q]), jnp.concatenate([data.qvel[None], v]), s)

    def _posed(self, model: Any, data: Any, qpos: jax.Array, qvel: jax.Array,
               action: jax.Array) -> Any:
        """``data`` posed at (qpos, qvel) with ctrl = action: body, geom and site poses
        (``mjx.kinematics``) and subtree centres of mass (``mjx.com_pos``), the rest of a
        forward pass (contacts, forces, accelerations) left as it was."""
        mjx = base.import_mjx()
        posed = data.replace(qpos=qpos, qvel=qvel, ctrl=action)
        return mjx.com_pos(model, mjx.kinematics(model, posed))

    @staticmethod
    def _as_stepped(posed: Any, time: jax.Array, q: jax.Array, v: jax.Array,
                    sensors: jax.Array, n: int, dt: jax.Array) -> Any:
        """The ``mjx.Data`` that ``n`` substeps of ``mjx.step`` would leave, from C MuJoCo's
        results q, v [2, ...] (the state the last substep started from, the state after it) and
        ``posed`` (``_posed`` at q[0], v[0]): qpos and qvel after it; posed at the state it
        started from, with that state's ``sensors``; as the next step's warm start the last
        substep's acceleration (v[1] - v[0]) / dt (what C MuJoCo keeps, to float rounding, for
        the Euler integrator without joint damping; a first guess either way)."""
        return posed.replace(qpos=q[1], qvel=v[1], sensordata=sensors, time=time + n * dt,
                             qacc_warmstart=(v[1] - v[0]) / dt)

    def _c_step(self, model: Any, data: Any, action: jax.Array, n_substeps: int = 1) -> Any:
        """``mjx_env.step``'s contract on C MuJoCo: ``n_substeps`` steps with ctrl = action."""
        q, v, s = self._c_run(model, data, jnp.broadcast_to(action, (n_substeps,) + action.shape))
        posed = self._posed(model, data, q[-2], v[-2], action)
        return self._as_stepped(posed, data.time, q[-2:], v[-2:], s[-1], n_substeps,
                                model.opt.timestep)

    def rollout(self, model: Any, state: Any, actions: jax.Array) -> tuple[Any, jax.Array]:
        """``Env.rollout``; with C physics the H steps' physics is one C call (one host call for
        a whole batch under ``vmap``), then the env's own step turns each step's result into its
        state, reward and observation. The states' ``data`` keep the start's body, geom and site
        poses (each step's reward and observation are computed from its own)."""
        if self._c is None:
            return super().rollout(model, state, actions)
        n, horizon = self.substeps, actions.shape[0]
        actions = jnp.clip(actions, self.action_low, self.action_high)
        q, v, s = self._c_run(model, state.data, jnp.repeat(actions, n, axis=0))
        ends = n * jnp.arange(1, horizon + 1)  # index of each control step's end in q, v
        pair = jnp.stack([ends - 1, ends], axis=1)  # [H, 2]: its last substep's start and end
        # the poses of all H steps as one batch: no step depends on the last (the physics is
        # done), and one wide batch costs XLA:CPU far less than H narrow ones inside the scan
        with level_barriers():
            posed = jax.vmap(self._posed, in_axes=(None, None, 0, 0, 0))(
                model, state.data, q[ends - 1], v[ends - 1], actions)
        xs = (actions, posed, q[pair], v[pair], s[ends - 1])

        def body(st, x):
            a, posed_t, q_step, v_step, sensors = x

            def stepped(model_, data, action, n_substeps):
                return self._as_stepped(posed_t, data.time, q_step, v_step, sensors,
                                        n_substeps, model_.opt.timestep)

            with on_model(self._pg, model) as env, level_barriers(), stepped_by(stepped):
                nxt = env.step(st, a)
            # The poses reach the reward and the observation only, not the states carried on:
            # XLA then drops the poses an env never reads (the cheetah's reward is a sensor)
            unposed = self._as_stepped(st.data, st.data.time, q_step, v_step, sensors,
                                       n, model.opt.timestep)
            nxt = nxt.replace(data=unposed)
            return nxt, (nxt, -nxt.reward)

        _, (states, costs) = jax.lax.scan(body, state, xs)
        return base.prepend(state, states), costs

    def observe(self, model: Any, state: Any) -> jax.Array:
        del model
        return state.obs
