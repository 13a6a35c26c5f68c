"""InHandManipulation (paper sec. 5 and appendix): turn a pen in the Adroit hand to a target axis.

The Adroit hand and pen are the ``gymnasium-robotics`` package's files (``adroit_pen.xml``, a port
of the DAPG pen-v0 task the paper used), loaded from the installed package and patched in code
with ``mujoco.MjSpec`` for MJX-JAX (see ``build_spec``): visual meshes, the table's legs and the
target's geoms are dropped (the target is only a marker; its axis lives in the env state), the
pen's cylinder becomes a capsule of the same length (MJX-JAX has no cylinder-box collision) with
the original body's mass and inertia kept, and contacts are explicit pen-hand and pen-table pairs
instead of the 193 broad-phase slots of the shipped model.

- State: ``PenState(qpos [30], qvel [30], goal [3])``: the hand's 24 joints then the pen's 6
  (3 slides, 3 hinges); goal = the target axis (unit vector).
- Control step 0.01 s = 5 steps of 0.002 s; 75 steps per episode. Actions in [-1, 1]^24 map to
  the position actuators' ranges, ``mean + a * half_range`` (DAPG).
- Starts: the model's initial pose (DAPG resets the hand and pen there); the target's x and y
  Euler angles ~ U(-1, 1) (DAPG's draw, gymnasium-robotics' ``euler2quat``).
- Reward (DAPG pen-v0, the paper's): with dist = |pen position - desired position| and
  sim = pen axis . goal: ``-dist + sim + 10 [dist < 0.075 and sim > 0.9]
  + 50 [dist < 0.075 and sim > 0.95] - 5 [pen height < 0.075]``; cost = -reward, of the state
  before the action.
- Observation (45): hand qpos (24), pen position (3), pen velocity (6), pen axis, goal, pen
  position - desired position, pen axis - goal.
- Success (DAPG's ``evaluate_success``): the goal achieved, dist < 0.075 and sim > 0.95, in more
  than 20 steps of the episode, not necessarily consecutive (``success_rule="count"``, 21).
  The paper's "for at least 20 steps" is this count.
- Episodes run their 75 steps: DAPG's pen-v0 also ends one when the pen drops (height < 0.075),
  gymnasium-robotics' port does not, and the authors' planner code runs fixed-length episodes.
- Bias (the authors' configuration): the pen's mass, inertia and friction x (1 + b), default b = 1
  (``body_mass``, ``body_inertia`` of the pen, ``body_subtreemass`` of the pen and the world,
  ``pair_friction`` of every pair, all of which involve the pen, and the pen's ``geom_friction``).
  MuJoCo's compile-time ``dof_invweight0`` (constraint softness) stays nominal.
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
from mpqjax.envs import defaults as task_defaults
from mpqjax.envs.base import Env, import_mjx

mjx = import_mjx()

SUBSTEPS = 5
PEN_HALF_LENGTH = 0.065  # the shipped cylinder's; site_xpos(top) - site_xpos(bottom) = 0.13 axis
DESIRED_POS = np.array([0.0, -0.2, 0.25], np.float32)  # the "eps_ball" site: where the pen belongs


def asset_path() -> str:
    """``adroit_pen.xml`` inside the installed gymnasium-robotics package (nothing downloaded)."""
    import importlib.util
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("the pen task needs the gymnasium-robotics package (pip install "
                          "gymnasium-robotics==1.4.2); it ships the Adroit hand model")
    root = list(spec.submodule_search_locations)[0]
    return os.path.join(root, "envs", "assets", "adroit_hand", "adroit_pen.xml")


def build_spec(path: str | None = None, iterations: int = 2, ls_iterations: int = 4,
               condim: int = 3) -> mujoco.MjSpec:
    """The shipped pen model, patched for MJX-JAX (each change is why it loads or runs fast)."""
    path = path or asset_path()
    shipped = mujoco.MjModel.from_xml_path(path)
    pen_id = shipped.body("Object").id
    pen_mass, pen_inertia = float(shipped.body_mass[pen_id]), shipped.body_inertia[pen_id].copy()
    pen_ipos = shipped.body_ipos[pen_id].copy()
    pen_iquat = shipped.body_iquat[pen_id].copy()

    spec = mujoco.MjSpec.from_file(path)
    # Visual only: meshes (and their geoms), the table legs, the target's and the pen's decor.
    for g in list(spec.geoms):
        drop = (g.type == mujoco.mjtGeom.mjGEOM_MESH
                or (g.type == mujoco.mjtGeom.mjGEOM_CYLINDER and g.name != "pen")
                or g.name in ("cli", "t_cli", "ground"))
        if drop:
            spec.delete(g)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    # Touch sensors make MJX compute contact forces in every step; no task quantity reads them.
    for sensor in list(spec.sensors):
        spec.delete(sensor)
    pen_body = spec.body("Object")
    pen = spec.geom("pen")
    pen.type = mujoco.mjtGeom.mjGEOM_CAPSULE
    pen.size = [0.015, PEN_HALF_LENGTH - 0.015, 0.0]  # same overall length as the cylinder
    pen.condim = condim
    # Keep the shipped body's inertia (its geoms, dropped decor included, made it up).
    pen_body.explicitinertial = True
    pen_body.mass = pen_mass
    pen_body.ipos = pen_ipos
    pen_body.iquat = pen_iquat
    pen_body.inertia = pen_inertia
    # Contacts: only the pen against the hand's collision geoms and the table (the shipped
    # hand-hand pairs go: the planner never needs the fingers to collide with each other).
    for pair in list(spec.pairs):
        spec.delete(pair)
    partners = []
    for g in spec.geoms:
        if g.name == "pen":
            continue
        if g.contype or g.conaffinity:
            partners.append(g)
        g.contype, g.conaffinity = 0, 0
    pen.contype, pen.conaffinity = 0, 0
    for i, g in enumerate(partners):
        if not g.name:
            g.name = f"collider_{i}"
        spec.add_pair(geomname1="pen", geomname2=g.name, condim=condim,
                      friction=[1.0, 1.0, 0.005, 0.0001, 0.0001])
    # A tendon limit that the joint limits already imply can never be active, but MJX-JAX
    # reserves a constraint row for every limited tendon: drop those (exact, checked per tendon
    # on the joint box), keep the real couplings (e.g. T_FFJ1c, FFJ0 with FFJ1).
    for name in redundant_tendon_limits(shipped):
        spec.tendon(name).limited = False
    opt = spec.option
    opt.iterations, opt.ls_iterations, opt.noslip_iterations = iterations, ls_iterations, 0
    opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    return spec


def redundant_tendon_limits(m: mujoco.MjModel) -> list[str]:
    """Fixed tendons whose length range contains every length the joint limits allow."""
    names = []
    for t in range(m.ntendon):
        if not m.tendon_limited[t]:
            continue
        lo = hi = 0.0
        ok = True
        for k in range(m.tendon_adr[t], m.tendon_adr[t] + m.tendon_num[t]):
            if m.wrap_type[k] != mujoco.mjtWrap.mjWRAP_JOINT:
                ok = False
                break
            j, coef = m.wrap_objid[k], m.wrap_prm[k]
            if not m.jnt_limited[j]:
                ok = False
                break
            a, b = coef * m.jnt_range[j]
            lo, hi = lo + min(a, b), hi + max(a, b)
        if ok and m.tendon_range[t, 0] <= lo and hi <= m.tendon_range[t, 1]:
            names.append(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_TENDON, t))
    return names


class PenState(NamedTuple):
    """qpos, qvel: [30] (hand 24, pen 6); goal: [3] target axis."""

    qpos: jax.Array
    qvel: jax.Array
    goal: jax.Array


def euler_to_quat(euler: jax.Array) -> jax.Array:
    """gymnasium-robotics' (and DAPG's) ``euler2quat``: [3] -> [4] (w, x, y, z)."""
    ai, aj, ak = euler[2] / 2, -euler[1] / 2, euler[0] / 2
    si, sj, sk = jnp.sin(ai), jnp.sin(aj), jnp.sin(ak)
    ci, cj, ck = jnp.cos(ai), jnp.cos(aj), jnp.cos(ak)
    cc, cs, sc, ss = ci * ck, ci * sk, si * ck, si * sk
    return jnp.stack([cj * cc + sj * ss, cj * cs - sj * sc, -(cj * ss + sj * cc), cj * sc - sj * cs])


def quat_z_axis(q: jax.Array) -> jax.Array:
    """The body z axis of a unit quaternion (w, x, y, z): third column of its rotation."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


class InHandPen(Env):
    """The Adroit pen task on MJX (impl="jax")."""

    name = "pen"
    obs_dim = 45
    action_dim = 24
    success_steps = 21  # DAPG: more than 20 steps with the goal achieved
    success_rule = "count"
    substeps = SUBSTEPS
    action_low = -np.ones(24, np.float32)
    action_high = np.ones(24, np.float32)
    defaults, episode_length = task_defaults.TASKS["pen"]

    c_fields = ("body_mass", "body_inertia", "body_subtreemass", "pair_friction", "geom_friction")

    def __init__(self, spec: mujoco.MjSpec | None = None, physics: str = "mjx"):
        spec = spec or build_spec()
        self.mj_model = spec.compile()
        m = self.mj_model
        self._nominal = base.put_model(m)
        self._data = base.make_data(m)
        self._pen = m.body("Object").id
        self._pen_geom = m.geom("pen").id
        self._top, self._bottom = m.site("object_top").id, m.site("object_bottom").id
        lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
        self._act_mean = jnp.asarray((lo + hi) / 2, jnp.float32)
        self._act_half = jnp.asarray((hi - lo) / 2, jnp.float32)
        # The pen is a child of the world with its own 6 joints: a one-body model gives its
        # pose from (qpos, qvel) without the hand's kinematics.
        self._pen_only = self._pen_model(spec)
        self._pen_data = base.make_data(self._pen_only_mj)
        self._init_physics(physics, m)

    def _pen_model(self, spec: mujoco.MjSpec) -> mjx.Model:
        s = mujoco.MjSpec()
        m, p = self.mj_model, self._pen
        # from the compiled model: the spec may hold the body's frame as Euler angles
        body = s.worldbody.add_body(name="Object", pos=m.body_pos[p], quat=m.body_quat[p])
        for j in range(m.body_jntadr[p], m.body_jntadr[p] + m.body_jntnum[p]):
            body.add_joint(type=mujoco.mjtJoint(m.jnt_type[j]), axis=m.jnt_axis[j],
                           pos=m.jnt_pos[j])
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.01, 0, 0], contype=0,
                      conaffinity=0)
        for name in ("object_top", "object_bottom"):
            body.add_site(name=name, pos=m.site_pos[m.site(name).id])
        self._pen_only_mj = s.compile()
        return base.put_model(self._pen_only_mj)

    def nominal_model(self) -> mjx.Model:
        return self._nominal

    def make_models(self, nominal: mjx.Model, bias: chex.Numeric) -> tuple[mjx.Model, mjx.Model]:
        scale = 1.0 + jnp.asarray(bias, jnp.float32)
        p, m = self._pen, nominal
        extra_mass = m.body_mass[p] * (scale - 1.0)
        biased = m.tree_replace({
            "body_mass": m.body_mass.at[p].multiply(scale),
            "body_inertia": m.body_inertia.at[p].multiply(scale),
            # the pen hangs from the world: its subtree and the world's contain its mass
            "body_subtreemass": m.body_subtreemass.at[p].add(extra_mass).at[0].add(extra_mass),
            "pair_friction": m.pair_friction * scale,
            "geom_friction": m.geom_friction.at[self._pen_geom].multiply(scale),
        })
        return nominal, biased

    def reset(self, key: chex.PRNGKey, model: mjx.Model) -> PenState:
        del model
        xy = jax.random.uniform(key, (2,), minval=-1.0, maxval=1.0)
        goal = quat_z_axis(euler_to_quat(jnp.concatenate([xy, jnp.zeros(1)])))
        qpos = jnp.asarray(self.mj_model.qpos0, jnp.float32)
        return PenState(qpos, jnp.zeros_like(qpos), goal)

    def pen_pose(self, state: PenState) -> tuple[jax.Array, jax.Array]:
        """(pen body position [3], pen axis [3], unit: bottom -> top) of a state."""
        d = mjx.kinematics(self._pen_only, self._pen_data.replace(qpos=state.qpos[-6:]))
        axis = (d.site_xpos[0] - d.site_xpos[1]) / (2 * PEN_HALF_LENGTH)
        return d.xpos[1], axis

    def cost(self, state: PenState) -> jax.Array:
        """Minus DAPG's pen-v0 reward (module docstring)."""
        pos, axis = self.pen_pose(state)
        dist = jnp.sqrt(jnp.sum((pos - DESIRED_POS) ** 2))
        sim = jnp.dot(axis, state.goal)
        close = dist < 0.075
        reward = (-dist + sim + 10.0 * (close & (sim > 0.9)) + 50.0 * (close & (sim > 0.95))
                  - 5.0 * (pos[2] < 0.075))
        return -reward

    def step(self, model: mjx.Model, state: PenState,
             action: jax.Array) -> tuple[PenState, jax.Array]:
        chex.assert_shape(action, (self.action_dim,))
        action = jnp.clip(action, self.action_low, self.action_high)
        ctrl = self._act_mean + action * self._act_half
        qpos, qvel = self.advance(model, state.qpos, state.qvel, ctrl)
        return PenState(qpos, qvel, state.goal), self.cost(state)

    def rollout(self, model: mjx.Model, state: PenState,
                actions: jax.Array) -> tuple[PenState, jax.Array]:
        actions = jnp.clip(actions, self.action_low, self.action_high)
        ctrl = self._act_mean + actions * self._act_half
        qpos, qvel, _ = self.advance_many(model, state.qpos, state.qvel, ctrl)
        horizon = actions.shape[0]
        states = PenState(jnp.concatenate([state.qpos[None], qpos]),
                          jnp.concatenate([state.qvel[None], qvel]),
                          jnp.broadcast_to(state.goal, (horizon + 1, 3)))
        return states, jax.vmap(self.cost)(jax.tree.map(lambda x: x[:-1], states))

    def observe(self, model: mjx.Model, state: PenState) -> jax.Array:
        del model
        pos, axis = self.pen_pose(state)
        return jnp.concatenate([state.qpos[:24], pos, state.qvel[-6:], axis, state.goal,
                                pos - DESIRED_POS, axis - state.goal])

    def in_success(self, model: mjx.Model, state: PenState) -> jax.Array:
        """DAPG's goal_achieved: the pen within 0.075 of its desired position and its axis . goal
        > 0.95."""
        del model
        pos, axis = self.pen_pose(state)
        return (jnp.sqrt(jnp.sum((pos - DESIRED_POS) ** 2)) < 0.075) & (
            jnp.dot(axis, state.goal) > 0.95)
