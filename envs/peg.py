"""SawyerPegInsertion (paper sec. 5 and appendix): put a peg held by a 7-DOF arm into a hole.

Our own MJCF (``assets/peg_insertion.xml``), in the spirit of mjrl's PegEnv that the authors used:
a torque-driven 7-DOF arm of capsules (shoulder pan/lift, upper-arm roll, elbow flex, forearm roll,
wrist flex, wrist roll; gears 20 then 10, controls in [-1, 1]), gravity off, a capsule peg in the
tool frame, and a square hole (half-width 5 cm, 10 cm deep) of four boxes on a table. Only the
peg touches anything (five explicit contact pairs: the table and the four walls).

- State: ``PegState(qpos [7], qvel [7], hole [3], target [3], ee [3], key)``. ``hole`` is where the
  hole really is (its bottom centre, drawn per episode: x = 0.65, y ~ U(-0.2, 0.2), the width of
  mjrl's U(0.1, 0.5)); ``target`` is the position sensor's latest reading of it; ``ee`` is the peg
  tip (kept in the state so that observing a planned state costs no kinematics); ``key`` draws
  the sensor's noise.
- Control step 0.02 s = 2 Euler steps of 0.01 s; episodes of 75 steps; starts: a fixed posture
  with the peg pointing down 0.3 m above the walls, joint angles + U(-0.05, 0.05).
- Cost (minus the paper's reward), with d = ee - target, the *reading*:
  ``c = ||d||_1 + 5 ||d||_2 - 5 * 1(||d||_2 < 0.06)``.
- Observation (25): ``[qpos, qvel, ee, target, ee - target, ||d||_1, ||d||_2]``.
- Success (physical, from the true hole): the tip within 6 cm of the hole's bottom centre, which
  the walls allow only with the peg inside the hole, for at least 5 consecutive steps.

Bias (``PegInsertion(bias="sensor")``, the paper's): the true world's sensor adds Gaussian noise
sigma = 10 cm to every reading, which enters the observation and hence the cost the real system
is scored by. The planner's model has a noiseless sensor, so it takes a reading for the truth: it
locates the hole at ``hole + (-b) (reading - hole)``, b in [-1, 0]. b = -1 (default) is the paper's
model, which puts the hole at each noisy reading; b = 0 is exact physics with the exact hole
(MPPI-true). Planner models never draw noise, so no planner can foresee the world's noise.

``PegInsertion(bias="mass")`` (``--env peg-mass``): the authors' other variant; a noiseless sensor
in both worlds and the planner's peg mass and inertia x (1 + b), default b = 1 (mass x 2).
"""

from __future__ import annotations

import os
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mpqjax.envs import base
from mpqjax.envs.base import Env, TaskDefaults, import_mjx

mjx = import_mjx()

XML_PATH = os.path.join(os.path.dirname(__file__), "assets", "peg_insertion.xml")

SENSOR_SIGMA = 0.1  # m, the true world's sensor noise (paper appendix)
SUCCESS_RADIUS = 0.06  # m, the reward's bonus radius; inside it the peg is in the hole
START_QPOS = np.array([0.0, -0.2, 0.0, 1.5, 0.0, 0.27, 0.0], np.float32)
HOLE_X, HOLE_Z, HOLE_Y_RANGE = 0.65, -0.9, 0.2
SUBSTEPS = 2


class PegModel(NamedTuple):
    """The physics and the sensor of one world (a pytree; every leaf is traced).

    mjx: the ``mjx.Model``. sensor_sigma: [] the std of the sensor's noise on each reading.
    reading_weight: [] where this world puts the hole: ``hole + w (reading - hole)``; 0 in the true
    world, -b in the planner's.
    """

    mjx: mjx.Model
    sensor_sigma: jax.Array
    reading_weight: jax.Array


class PegState(NamedTuple):
    """qpos, qvel: [7]; hole, target, ee: [3]; key: the sensor's PRNG key."""

    qpos: jax.Array
    qvel: jax.Array
    hole: jax.Array
    target: jax.Array
    ee: jax.Array
    key: jax.Array


class PegInsertion(Env):
    """Peg insertion with a noisy target sensor (``bias="sensor"``) or a wrong peg mass."""

    obs_dim = 25
    action_dim = 7
    episode_length = 75
    success_steps = 5
    substeps = SUBSTEPS
    action_low = -np.ones(7, np.float32)
    action_high = np.ones(7, np.float32)

    def __init__(self, bias: str = "sensor", xml_path: str = XML_PATH, physics: str = "mjx"):
        if bias not in ("sensor", "mass"):
            raise ValueError(f"bias must be 'sensor' or 'mass', got {bias!r}")
        self.bias_kind = bias
        # the sensor bias lives in PegModel (the mocap hole), not in the mjx.Model
        self.c_fields = () if bias == "sensor" else ("body_mass", "body_inertia",
                                                     "body_subtreemass")
        self.name = "peg" if bias == "sensor" else "peg-mass"
        if bias == "sensor":
            self.bias_range = (-1.0, 0.0)
            self.bias_low_inclusive = True
            self.bias_meaning = ("the planner locates the hole at hole + (-b)(reading - hole); "
                                 "-1 = noiseless-sensor model, 0 = exact hole")
        else:
            self.bias_range = (-1.0, None)
            self.bias_meaning = "the planner's peg mass and inertia x (1 + b)"
        self.defaults = TaskDefaults(
            horizon=20, particles=100, variance=0.25, temperature=0.1,
            filter_coeffs=(0.25, 0.8, 0.0), step_size=0.9, discount=0.99,
            buffer_size=3000, batch_size=64, bias=-1.0 if bias == "sensor" else 1.0,
            lambda_0=1.0, lambda_final=0.85, total_steps=75_000, eval_every=3000,
            eval_episodes=30, ppo_steps=20_000_000, ppo_eval_every=40_000)
        self._xml_path = xml_path
        self.mj_model = mujoco.MjModel.from_xml_path(xml_path)
        self._mjx = base.put_model(self.mj_model)
        self._data = base.make_data(self.mj_model)
        self._tip_id = self.mj_model.site("peg_tip").id
        self._peg = self.mj_model.body("peg").id
        self._init_physics(physics, self.mj_model)

    def c_model(self, mj_model: mujoco.MjModel) -> mujoco.MjModel:
        """The same arm, peg and hole with one sensor: the peg tip's world position."""
        spec = mujoco.MjSpec.from_file(self._xml_path)
        spec.add_sensor(name="peg_tip_pos", type=mujoco.mjtSensor.mjSENS_FRAMEPOS,
                        objtype=mujoco.mjtObj.mjOBJ_SITE, objname="peg_tip")
        m = spec.compile()
        assert (m.nq, m.nv, m.nu, m.nbody) == (mj_model.nq, mj_model.nv, mj_model.nu,
                                               mj_model.nbody)
        return m

    def nominal_model(self) -> PegModel:
        sigma = SENSOR_SIGMA if self.bias_kind == "sensor" else 0.0
        # committed to the mjx.Model's device like every other leaf (and like the output of a
        # jitted make_models): a jitted function called with both would otherwise compile twice
        device = next(iter(jax.tree.leaves(self._mjx)[0].devices()))
        return PegModel(self._mjx, *jax.device_put((jnp.float32(sigma), jnp.float32(0.0)), device))

    def make_models(self, nominal: PegModel, bias: chex.Numeric) -> tuple[PegModel, PegModel]:
        b = jnp.asarray(bias, jnp.float32)
        if self.bias_kind == "sensor":
            return nominal, PegModel(nominal.mjx, jnp.float32(0.0), -b)
        m = nominal.mjx
        scale = jnp.ones((m.nbody,), jnp.float32).at[self._peg].set(1.0 + b)
        # body_subtreemass too, so that it stays the sum of the masses it summarises
        biased = m.tree_replace({
            "body_mass": m.body_mass * scale,
            "body_inertia": m.body_inertia * scale[:, None],
            "body_subtreemass": m.body_subtreemass + m.body_mass[self._peg] * b * self._ancestors()})
        return nominal, PegModel(biased, nominal.sensor_sigma, nominal.reading_weight)

    def _ancestors(self) -> np.ndarray:
        """[nbody] 1 for the peg and every body above it (their subtree contains the peg)."""
        mask = np.zeros(self.mj_model.nbody, np.float32)
        b = self._peg
        while b > 0:
            mask[b] = 1.0
            b = self.mj_model.body_parentid[b]
        mask[0] = 1.0
        return mask

    # ----------------------------------------------------------------- physics
    def _tip(self, model: PegModel, qpos: jax.Array) -> jax.Array:
        data = mjx.kinematics(model.mjx, self._data.replace(qpos=qpos))
        return data.site_xpos[self._tip_id]

    def _read(self, key: chex.PRNGKey, model: PegModel, hole: jax.Array) -> jax.Array:
        return hole + model.sensor_sigma * jax.random.normal(key, (3,))

    def reset(self, key: chex.PRNGKey, model: PegModel) -> PegState:
        k_q, k_hole, k_read, k_next = jax.random.split(key, 4)
        qpos = jnp.asarray(START_QPOS) + jax.random.uniform(k_q, (7,), minval=-0.05, maxval=0.05)
        y = jax.random.uniform(k_hole, (), minval=-HOLE_Y_RANGE, maxval=HOLE_Y_RANGE)
        hole = jnp.stack([jnp.float32(HOLE_X), y, jnp.float32(HOLE_Z)])
        target = self._read(k_read, model, hole)
        return PegState(qpos, jnp.zeros(7), hole, target, self._tip(model, qpos), k_next)

    def cost(self, state: PegState) -> jax.Array:
        """c = ||d||_1 + 5 ||d||_2 - 5 * 1(||d||_2 < 0.06), d = ee - target (the reading)."""
        d = state.ee - state.target
        l2 = jnp.sqrt(jnp.sum(d ** 2))
        return jnp.sum(jnp.abs(d)) + 5.0 * l2 - 5.0 * (l2 < SUCCESS_RADIUS)

    def step(self, model: PegModel, state: PegState,
             action: jax.Array) -> tuple[PegState, jax.Array]:
        chex.assert_shape(action, (self.action_dim,))
        action = jnp.clip(action, self.action_low, self.action_high)
        hole, target, k_next = self._sense(model, state.hole, state.target, state.key)
        qpos, qvel = self.advance(model.mjx, state.qpos, state.qvel, action, hole[None])
        ee = self._tip(model, qpos)
        return PegState(qpos, qvel, hole, target, ee, k_next), self.cost(state)

    def _sense(self, model: PegModel, hole: jax.Array, target: jax.Array,
               key: chex.PRNGKey) -> tuple[jax.Array, jax.Array, jax.Array]:
        """The non-physical part of a step: where this world puts the hole (the mocap body) and
        the sensor's next reading of it; (hole, target, next key)."""
        hole = hole + model.reading_weight * (target - hole)
        k_read, k_next = jax.random.split(key)
        return hole, self._read(k_read, model, hole), k_next

    def rollout(self, model: PegModel, state: PegState,
                actions: jax.Array) -> tuple[PegState, jax.Array]:
        actions = jnp.clip(actions, self.action_low, self.action_high)
        # The hole and the readings do not depend on the arm: their whole sequence first, then
        # the physics with the hole as a per-step mocap input.
        def sense(carry, _):
            out = self._sense(model, *carry)
            return out, out

        _, (holes, targets, keys) = jax.lax.scan(
            sense, (state.hole, state.target, state.key), None, length=actions.shape[0])
        qpos, qvel, tips = self.advance_many(model.mjx, state.qpos, state.qvel, actions,
                                             holes[:, None])
        # C MuJoCo's own kinematics gives the tip (c_model's sensor); MJX recomputes it
        ee = jax.vmap(self._tip, in_axes=(None, 0))(model, qpos) if tips is None else tips
        states = jax.tree.map(lambda x, xs: jnp.concatenate([x[None], xs]), state,
                              PegState(qpos, qvel, holes, targets, ee, keys))
        return states, jax.vmap(self.cost)(jax.tree.map(lambda x: x[:-1], states))

    def observe(self, model: PegModel, state: PegState) -> jax.Array:
        del model
        d = state.ee - state.target
        return jnp.concatenate([state.qpos, state.qvel, state.ee, state.target, d,
                                jnp.sum(jnp.abs(d))[None], jnp.sqrt(jnp.sum(d ** 2))[None]])

    def in_success(self, model: PegModel, state: PegState) -> jax.Array:
        """Peg in the hole: the tip within 6 cm of the true hole's bottom centre."""
        del model
        return jnp.sqrt(jnp.sum((state.ee - state.hole) ** 2)) < SUCCESS_RADIUS
