"""Validation protocol (paper sec. 5 and appendix, "Validation").

Every method is scored on the same ``N_eval`` fixed start states, drawn once from one validation
seed shared by every method and training seed, by running the planner closed-loop on the true
world for ``episode_length`` steps. All episodes run as one batch (episodes x particles in one
MJX call). Lambda is frozen at the value it has when validation starts.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional

import chex
import jax
import jax.numpy as jnp

from mpqjax import adaptive_lambda, mppi

VALIDATION_SEED = 20210503  # shared by every method and run; never derived from a training seed


def validation_starts(env: Any, num_episodes: int, seed: int = VALIDATION_SEED) -> Any:
    """The fixed start states: pytree with leaves [E, ...] (from the true nominal model)."""
    keys = jax.random.split(jax.random.PRNGKey(seed), num_episodes)
    model = env.nominal_model()
    return jax.vmap(lambda k: env.reset(k, model))(keys)


class EvalResult(NamedTuple):
    """reward: [E] episode reward (sum of -cost); cost: [E, L] per-step costs; success: [E] bool
    (see ``succeeded``; all False for a task without a success condition); ess: [E] the mean over
    the episode's steps of the planner's effective sample size 1 / sum_k w_k^2 (NaN for a
    controller without sample weights, e.g. a PPO policy); states: with ``keep_states``, the
    state after each action (s_1 .. s_L), leaves [E, L, ...], else None; lambda_: [E, L] the λ
    a controller reports at each (s_t, a_t) (the adaptive rule's one-step λ), else None."""

    reward: jax.Array
    cost: jax.Array
    success: jax.Array
    ess: jax.Array
    states: Any = None
    lambda_: Any = None


def longest_run(flags: jax.Array) -> jax.Array:
    """Length of the longest run of consecutive True values along the last axis: [..., L] -> [...]."""

    def body(carry, f):
        run, best = carry
        run = jnp.where(f, run + 1, 0)
        return (run, jnp.maximum(best, run)), None

    zeros = jnp.zeros(flags.shape[:-1], jnp.int32)
    (_, best), _ = jax.lax.scan(body, (zeros, zeros), jnp.moveaxis(flags, -1, 0))
    return best


def succeeded(env: Any, flags: jax.Array) -> jax.Array:
    """[..., L] per-step success flags -> [...] bool, by the task's rule: ``env.success_rule``
    "consecutive" (default: ``env.success_steps`` steps in a row) or "count" (at least
    ``env.success_steps`` steps anywhere in the episode). False for a task without success."""
    if getattr(env, "success_steps", None) is None:
        return jnp.zeros(flags.shape[:-1], bool)
    rule = getattr(env, "success_rule", "consecutive")
    if rule == "count":
        return jnp.sum(flags, axis=-1) >= env.success_steps
    if rule != "consecutive":
        raise ValueError(f"success_rule must be 'consecutive' or 'count', got {rule!r}")
    return longest_run(flags) >= env.success_steps


# A controller for validation: (key, controller_state, env_state) -> (action, controller_state),
# or (action, controller_state, ess) for a sampling planner that reports its weights' ESS, or
# (action, controller_state, ess, λ) for one that also reports the λ it blended with.
Controller = Callable[[chex.PRNGKey, Any, Any], tuple[jax.Array, Any]]


def run_controller(key: chex.PRNGKey, env: Any, true_model: Any, starts: Any, episode_length: int,
                   controller: Controller, controller_state: Any,
                   keep_states: bool = False) -> EvalResult:
    """Closed-loop episodes of any controller in the true world: the one validation code path.

    Args:
      key: PRNG key, consumed (one stream per episode).
      env: the task.
      true_model: the world the actions are executed in.
      starts: start states, leaves [E, ...].
      episode_length: L steps per episode.
      controller: ``(key, c_state, s) -> (action [A], c_state)``, or ``(action, c_state, ess
        [])`` to report a planner's effective sample size, or ``(action, c_state, ess [], λ
        [])`` to report its λ at (s, action) too.
      controller_state: its initial state (shared by every episode), e.g. the planner's warm start.
      keep_states: also return every state of every episode (static; for rendering an episode).
    Returns:
      ``EvalResult`` with reward [E], cost [E, L], success [E], ess [E] and (from a controller
      that reports it) lambda_ [E, L]; success is judged on the states reached after each
      action (s_1 .. s_L).
    """
    num = jax.tree.leaves(starts)[0].shape[0]

    def episode(k, s0, controller_state):
        def body(carry, k_t):
            s, c_state = carry
            out = controller(k_t, c_state, s)
            action, c_state = out[:2]
            ess = out[2] if len(out) > 2 else jnp.float32(jnp.nan)
            lam = out[3] if len(out) > 3 else None
            s, cost = env.step(true_model, s, action)
            return (s, c_state), (cost, env.in_success(true_model, s), ess,
                                  s if keep_states else None, lam)

        _, out = jax.lax.scan(body, (s0, controller_state), jax.random.split(k, episode_length))
        return out

    # The controller's state goes in broadcast to every episode: it becomes per-episode after one
    # step, and a scan carry that starts shared makes vmap batch the episode's whole body (the
    # planner's rollouts included) twice while tracing. Same program, cheaper to trace.
    per_episode = jax.tree.map(lambda x: jnp.broadcast_to(x, (num,) + jnp.shape(x)),
                               controller_state)
    costs, flags, ess, states, lam = jax.vmap(episode)(jax.random.split(key, num), starts,
                                                       per_episode)
    return EvalResult(reward=jnp.sum(env.reward(costs), axis=-1), cost=costs,
                      success=succeeded(env, flags), ess=jnp.mean(ess, axis=-1), states=states,
                      lambda_=lam)


def run_episodes(key: chex.PRNGKey, env: Any, config: mppi.MPPIConfig, params: mppi.MPPIParams,
                 true_model: Any, planner_model: Any, starts: Any, episode_length: int,
                 q_fn: Optional[Callable] = None, keep_states: bool = False) -> EvalResult:
    """Closed-loop MPPI / MPQ(lambda) episodes: plan on ``planner_model``, act on ``true_model``.

    ``params.lambda_`` is used as given (frozen during validation); ``q_fn`` None is plain MPPI.
    A ``q_fn`` of the adaptive λ (it returns an ``adaptive_lambda.QEstimate``) also gives the
    rule's one-step λ at each (s_t, a_t), on the planner's model (``EvalResult.lambda_``).
    Every episode starts from a zero warm start. See ``run_controller`` for the shapes.
    """
    s0 = jax.tree.map(lambda x: x[0], starts)
    adaptive = adaptive_lambda.is_adaptive(q_fn, planner_model, s0, config.action_dim)

    def planner(k, plan_state, s):
        action, plan_state, info = mppi.plan(k, config, params, plan_state, planner_model, s,
                                             mppi.planner_dynamics(env), q_fn)
        if adaptive:
            return (action, plan_state, info.ess,
                    adaptive_lambda.one_step(q_fn(planner_model, s, action)))
        return action, plan_state, info.ess

    return run_controller(key, env, true_model, starts, episode_length, planner,
                          mppi.init(config), keep_states)
