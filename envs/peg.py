"""SawyerPegInsertion (paper sec. 5 and appendix): put a peg held by a 7-DOF arm into a hole.

The task as the authors ran it (their public mjrl PegEnv and mjmpc planner configuration):

- Physics (``model="authors"``, ``assets/peg_authors.xml``, our own MJCF written from the facts of
  theirs): a PR2-style arm of capsules and spheres with joint limits, damping and armature as
  theirs, torque motors (gear 20 on the shoulder pan, 10 on the others, controls in [-1, 1]),
  masses from the geoms, gravity off, RK4 at 0.01 s x 2 substeps (0.02 s per control step), 20
  solver iterations; the arm's links touch the table and the walls (not each other), and so does
  a cylinder peg of radius 2.8 cm in a 6.6 cm square hole 10 cm deep (5 mm clearance). On the MJX
  backend the peg is a capsule of the same radius, length and inertia (MJX-JAX has no
  cylinder-box collision); C MuJoCo, the CPU default, keeps the cylinder.
- Start: the arm at rest at its fixed initial pose (all joint angles 0); only the hole moves, its
  bottom centre at (0, y, -0.5) with y ~ U(0.3, 0.5) (the range of the authors' later env, which
  their table fits; the original mjrl PegEnv drew U(0.1, 0.5), off the table's near edge).
- State: ``PegState(qpos [7], qvel [7], hole [3], target [3], ee [3], key)``: ``hole`` is the true
  hole bottom, ``target`` the position sensor's latest reading of it, ``ee`` the peg bottom, and
  ``key`` draws the sensor's noise.
- Reward (the paper's), with d = ee - g for this world's goal point g:
  ``r = -||d||_1 - 5 ||d||_2 + 5 * 1(||d||_2 < 0.06)``; the cost is -r. The true world's goal is
  the **true** hole bottom.
- Observation (25, the paper's): ``[qpos, qvel, ee, target, ee - target, ||ee - target||_1,
  ||ee - target||_2]``: the target entry and what is derived from it are the **noisy reading**.
- Success (the authors' count): the peg bottom within 6 cm of the true hole bottom in more than 5
  steps of the episode, not necessarily consecutive (``success_rule="count"``, 6 steps).

Bias (``bias="sensor"``, the paper's): the true world's sensor adds Gaussian noise sigma = 10 cm per
axis, fresh at every step. The planner copies the true state, so its physics and its walls are
the true world's; its sensor is noiseless, so it believes the target sits at
``g = hole + (-b) (reading - hole)``, b in [-1, 0], and holds that reading over the horizon
(b = -1, the default, is the authors' model with the cost target at the latest reading; b = 0 is
MPPI with the true target). Planner models never draw noise, so no planner can foresee the world's.

Options (``envs.make("peg:scoring=reading,walls=reading,model=v0")``), the earlier task's
choices, each kept so that its verdict can be explained; every run writes them to results.json:

- ``scoring``: ``true-hole`` (the authors') or ``reading``: the true world's reward is measured
  against the noisy reading, as our earlier task did.
- ``walls``: ``true-hole`` (the authors') or ``reading``: the planner moves the whole hole, walls
  included, to its believed target, as our earlier task did.
- ``model``: ``authors`` or ``v0`` (``assets/peg_insertion.xml``, the earlier physics: a
  capsule arm without joint limits of which only the peg collides, 22 mm of clearance, Euler,
  4 solver iterations; start a fixed posture + U(-0.05, 0.05), hole at (0.65, U(-0.2, 0.2), -0.9)).
- ``success``: ``count`` (the authors') or ``consecutive`` (5 steps in a row, as we counted before).

``peg-v0`` is the earlier task whole (``model=v0,scoring=reading,walls=reading,success=consecutive``),
which made ``results/peg-s1.0``.

``PegInsertion(bias="mass")`` (``--env peg-mass``): the authors' other variant; a noiseless sensor
in both worlds and the planner's peg mass and inertia x (1 + b), default b = 1 (mass x 2).
"""

from __future__ import annotations

import dataclasses
import os
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mpqjax.envs import PEG_OPTIONS, PEG_V0, base
from mpqjax.envs import defaults as task_defaults
from mpqjax.envs.base import Env, barriered, import_mjx

mjx = import_mjx()

ASSETS = os.path.join(os.path.dirname(__file__), "assets")
SENSOR_SIGMA = 0.1  # m, the true world's sensor noise (paper appendix)
SUCCESS_RADIUS = 0.06  # m, the reward's bonus radius; inside it the peg is in the hole
SUBSTEPS = 2


@dataclasses.dataclass(frozen=True)
class PegPhysics:
    """One arm-and-hole model file and the start states that go with it.

    xml: the MJCF. start_qpos: [7] joint angles at reset, plus U(-start_noise, start_noise) each.
    hole_x, hole_z: the hole bottom's fixed coordinates; hole_y: the range of its per-episode y.
    """

    name: str
    xml: str
    start_qpos: tuple
    start_noise: float
    hole_x: float
    hole_y: tuple
    hole_z: float


MODELS = {
    "authors": PegPhysics("authors", os.path.join(ASSETS, "peg_authors.xml"), (0.0,) * 7, 0.0,
                          0.0, (0.3, 0.5), -0.5),
    "v0": PegPhysics("v0", os.path.join(ASSETS, "peg_insertion.xml"),
                     (0.0, -0.2, 0.0, 1.5, 0.0, 0.27, 0.0), 0.05, 0.65, (-0.2, 0.2), -0.9),
}

# The task's options and their values; the first value is the default (the authors' task).
OPTIONS, V0 = PEG_OPTIONS, PEG_V0  # defined with the registry, as plain data


class PegModel(NamedTuple):
    """The physics and the perception of one world (a pytree; every leaf is traced).

    mjx: the ``mjx.Model``. sensor_sigma: [] the std of the sensor's noise on a fresh reading.
    live_sensor: [] 1 if each step takes a fresh reading (the true world), 0 if the last reading
    is held (a planner's model). goal_weight: [] this world's goal (its cost target) sits at
    ``hole + w (reading - hole)``. wall_weight: [] its walls sit at ``hole + v (reading - hole)``.
    """

    mjx: mjx.Model
    sensor_sigma: jax.Array
    live_sensor: jax.Array
    goal_weight: jax.Array
    wall_weight: jax.Array


class PegState(NamedTuple):
    """qpos, qvel: [7]; hole, target, ee: [3]; key: the sensor's PRNG key."""

    qpos: jax.Array
    qvel: jax.Array
    hole: jax.Array
    target: jax.Array
    ee: jax.Array
    key: jax.Array


def split_options(options: dict) -> dict:
    """The full option set: defaults filled in, each value checked (ValueError naming it)."""
    unknown = set(options) - set(OPTIONS)
    if unknown:
        raise ValueError(f"unknown peg option(s) {sorted(unknown)}; valid: {', '.join(OPTIONS)}")
    out = {}
    for key, values in OPTIONS.items():
        value = options.get(key, values[0])
        if value not in values:
            raise ValueError(f"peg option {key}={value!r}: valid values {', '.join(values)}")
        out[key] = value
    return out


class PegInsertion(Env):
    """Peg insertion with a noisy target sensor (``bias="sensor"``) or a wrong peg mass."""

    obs_dim = 25
    action_dim = 7
    episode_length = task_defaults.PEG_EPISODE_LENGTH
    substeps = SUBSTEPS
    action_low = -np.ones(7, np.float32)
    action_high = np.ones(7, np.float32)

    def __init__(self, bias: str = "sensor", physics: str = "mjx", name: str | None = None,
                 **options: str):
        if bias not in ("sensor", "mass"):
            raise ValueError(f"bias must be 'sensor' or 'mass', got {bias!r}")
        self.options = split_options(options)
        self.bias_kind = bias
        self.geometry = MODELS[self.options["model"]]
        self.success_rule = self.options["success"]
        # the authors' "more than 5 steps"; ours before: 5 in a row
        self.success_steps = 6 if self.success_rule == "count" else 5
        # the sensor bias lives in PegModel (the mocap walls and the goal), not in the mjx.Model
        self.c_fields = () if bias == "sensor" else ("body_mass", "body_inertia",
                                                     "body_subtreemass")
        self.name = name or ("peg" if bias == "sensor" else "peg-mass")
        self.defaults = task_defaults.TASKS["peg" if bias == "sensor" else "peg-mass"][0]
        self.mj_model = mujoco.MjModel.from_xml_path(self.geometry.xml)
        mjx_model = self._mjx_model()
        self._mjx = base.put_model(mjx_model)
        self._data = base.make_data(mjx_model)
        self._tip_id = self.mj_model.site("peg_tip").id
        self._peg = self.mj_model.body("peg").id
        self._mocap_base, self._mocap_follow, self._hole0 = self._mocap_layout()
        self._init_physics(physics, self.mj_model)

    def _mjx_model(self) -> mujoco.MjModel:
        """The model MJX steps: the same, with a capsule for a cylinder peg (same radius, same
        ends, and the cylinder's mass and inertia written back so that only the collision shape
        differs)."""
        spec = mujoco.MjSpec.from_file(self.geometry.xml)
        cylinders = [g for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_CYLINDER]
        if not cylinders:
            return self.mj_model
        for g in cylinders:
            a, b = np.asarray(g.fromto[:3]), np.asarray(g.fromto[3:])
            r = g.size[0]
            axis = (b - a) / np.linalg.norm(b - a)
            g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
            g.fromto = np.concatenate([a + r * axis, b - r * axis])
        m = spec.compile()
        for field in ("body_mass", "body_inertia", "body_ipos", "body_iquat"):
            getattr(m, field)[...] = getattr(self.mj_model, field)
        mujoco.mj_setConst(m, mujoco.MjData(m))
        return m

    def _mocap_layout(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where each mocap body sits for the nominal hole, which of its axes follow the walls'
        position (``mocap_pos = base + follow * (walls - nominal hole)``, [nmocap, 3] each), and
        the nominal hole [3]. The body named ``sides`` (the long walls along y) follows in x and
        z only."""
        m = self.mj_model
        bodies = sorted((b for b in range(m.nbody) if m.body_mocapid[b] >= 0),
                        key=lambda b: m.body_mocapid[b])
        base_pos = np.stack([m.body_pos[b] for b in bodies])
        follow = np.stack([np.array([1.0, 0.0, 1.0]) if m.body(b).name == "sides" else np.ones(3)
                           for b in bodies])
        return (base_pos.astype(np.float32), follow.astype(np.float32),
                m.body("hole").pos.astype(np.float32).copy())

    def c_model(self, mj_model: mujoco.MjModel) -> mujoco.MjModel:
        """The same arm, peg and hole with one sensor: the peg bottom's world position."""
        spec = mujoco.MjSpec.from_file(self.geometry.xml)
        spec.add_sensor(name="peg_tip_pos", type=mujoco.mjtSensor.mjSENS_FRAMEPOS,
                        objtype=mujoco.mjtObj.mjOBJ_SITE, objname="peg_tip")
        m = spec.compile()
        assert (m.nq, m.nv, m.nu, m.nbody) == (mj_model.nq, mj_model.nv, mj_model.nu,
                                               mj_model.nbody)
        return m

    def nominal_model(self) -> PegModel:
        sigma = SENSOR_SIGMA if self.bias_kind == "sensor" else 0.0
        goal = 1.0 if self.options["scoring"] == "reading" else 0.0
        # committed to the mjx.Model's device like every other leaf (and like the output of a
        # jitted make_models): a jitted function called with both would otherwise compile twice
        device = next(iter(jax.tree.leaves(self._mjx)[0].devices()))
        scalars = jax.device_put(tuple(jnp.float32(x) for x in (sigma, 1.0, goal, 0.0)), device)
        return PegModel(self._mjx, *scalars)

    def make_models(self, nominal: PegModel, bias: chex.Numeric) -> tuple[PegModel, PegModel]:
        b = jnp.asarray(bias, jnp.float32)
        zero = jnp.float32(0.0)
        if self.bias_kind == "sensor":
            walls = -b if self.options["walls"] == "reading" else zero
            return nominal, PegModel(nominal.mjx, zero, zero, -b, walls)
        m = nominal.mjx
        scale = jnp.ones((m.nbody,), jnp.float32).at[self._peg].set(1.0 + b)
        # body_subtreemass too, so that it stays the sum of the masses it summarises
        biased = m.tree_replace({
            "body_mass": m.body_mass * scale,
            "body_inertia": m.body_inertia * scale[:, None],
            "body_subtreemass": m.body_subtreemass + m.body_mass[self._peg] * b * self._ancestors()})
        return nominal, PegModel(biased, nominal.sensor_sigma, zero, nominal.goal_weight,
                                 nominal.wall_weight)

    def _ancestors(self) -> np.ndarray:
        """[nbody] 1 for the peg's body and every body above it (their subtree contains it)."""
        mask = np.zeros(self.mj_model.nbody, np.float32)
        b = self._peg
        while b > 0:
            mask[b] = 1.0
            b = self.mj_model.body_parentid[b]
        mask[0] = 1.0
        return mask

    # ----------------------------------------------------------------- physics
    def _tip(self, model: PegModel, qpos: jax.Array) -> jax.Array:
        # the arm is 10 bodies deep: traced with the tree-level fusion barriers (mjx_patch)
        data = barriered(mjx.kinematics)(model.mjx, self._data.replace(qpos=qpos))
        return data.site_xpos[self._tip_id]

    def _read(self, key: chex.PRNGKey, model: PegModel, hole: jax.Array) -> jax.Array:
        return hole + model.sensor_sigma * jax.random.normal(key, (3,))

    def mocap(self, walls: jax.Array) -> jax.Array:
        """[3] the walls' hole-bottom point -> [nmocap, 3] the mocap bodies' positions."""
        return jnp.asarray(self._mocap_base) + jnp.asarray(self._mocap_follow) * (
            walls - jnp.asarray(self._hole0))

    def reset(self, key: chex.PRNGKey, model: PegModel) -> PegState:
        g = self.geometry
        k_q, k_hole, k_read, k_next = jax.random.split(key, 4)
        qpos = jnp.asarray(g.start_qpos, jnp.float32)
        if g.start_noise:
            qpos = qpos + jax.random.uniform(k_q, (7,), minval=-g.start_noise,
                                             maxval=g.start_noise)
        y = jax.random.uniform(k_hole, (), minval=g.hole_y[0], maxval=g.hole_y[1])
        hole = jnp.stack([jnp.float32(g.hole_x), y, jnp.float32(g.hole_z)])
        target = self._read(k_read, model, hole)
        return PegState(qpos, jnp.zeros(7), hole, target, self._tip(model, qpos), k_next)

    def goal(self, model: PegModel, state: PegState) -> jax.Array:
        """[3] the point this world's cost is measured against: hole + w (reading - hole)."""
        return state.hole + model.goal_weight * (state.target - state.hole)

    def walls(self, model: PegModel, state: PegState) -> jax.Array:
        """[3] where this world's walls put the hole bottom: hole + v (reading - hole)."""
        return state.hole + model.wall_weight * (state.target - state.hole)

    def cost(self, model: PegModel, state: PegState) -> jax.Array:
        """c = ||d||_1 + 5 ||d||_2 - 5 * 1(||d||_2 < 0.06), d = ee - goal (minus the reward)."""
        d = state.ee - self.goal(model, state)
        l2 = jnp.sqrt(jnp.sum(d ** 2))
        return jnp.sum(jnp.abs(d)) + 5.0 * l2 - 5.0 * (l2 < SUCCESS_RADIUS)

    def _sense(self, model: PegModel, state: PegState) -> tuple[jax.Array, jax.Array]:
        """The non-physical part of a step: the next reading (fresh, or the last one held) and
        the next key."""
        k_read, k_next = jax.random.split(state.key)
        fresh = self._read(k_read, model, state.hole)
        return state.target + model.live_sensor * (fresh - state.target), k_next

    def step(self, model: PegModel, state: PegState,
             action: jax.Array) -> tuple[PegState, jax.Array]:
        chex.assert_shape(action, (self.action_dim,))
        action = jnp.clip(action, self.action_low, self.action_high)
        target, k_next = self._sense(model, state)
        qpos, qvel = self.advance(model.mjx, state.qpos, state.qvel, action,
                                  self.mocap(self.walls(model, state)))
        ee = self._tip(model, qpos)
        return PegState(qpos, qvel, state.hole, target, ee, k_next), self.cost(model, state)

    def rollout(self, model: PegModel, state: PegState,
                actions: jax.Array) -> tuple[PegState, jax.Array]:
        actions = jnp.clip(actions, self.action_low, self.action_high)
        # The readings do not depend on the arm: their whole sequence first, then the physics
        # with the walls as a per-step mocap input.
        def sense(s, _):
            target, key = self._sense(model, s)
            s_next = s._replace(target=target, key=key)
            return s_next, (s_next.target, s_next.key, self.mocap(self.walls(model, s)))

        _, (targets, keys, mocap) = jax.lax.scan(sense, state, None, length=actions.shape[0])
        qpos, qvel, tips = self.advance_many(model.mjx, state.qpos, state.qvel, actions, mocap)
        # C MuJoCo's own kinematics gives the tip (c_model's sensor); MJX recomputes it
        ee = jax.vmap(self._tip, in_axes=(None, 0))(model, qpos) if tips is None else tips
        holes = jnp.broadcast_to(state.hole, targets.shape)
        states = jax.tree.map(lambda x, xs: jnp.concatenate([x[None], xs]), state,
                              PegState(qpos, qvel, holes, targets, ee, keys))
        costs = jax.vmap(self.cost, in_axes=(None, 0))(
            model, jax.tree.map(lambda x: x[:-1], states))
        return states, costs

    def observe(self, model: PegModel, state: PegState) -> jax.Array:
        del model
        d = state.ee - state.target
        return jnp.concatenate([state.qpos, state.qvel, state.ee, state.target, d,
                                jnp.sum(jnp.abs(d))[None], jnp.sqrt(jnp.sum(d ** 2))[None]])

    def in_success(self, model: PegModel, state: PegState) -> jax.Array:
        """Peg in the hole: its bottom within 6 cm of the true hole's bottom centre."""
        del model
        return jnp.sqrt(jnp.sum((state.ee - state.hole) ** 2)) < SUCCESS_RADIUS
