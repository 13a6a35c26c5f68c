"""MPPI over any JAX dynamics, scoring particles by the blended Q-estimate (paper sec. 4, eq. 11).

The planner keeps a mean action sequence ``mean[H, A]`` (its warm start). One iteration:

1. sample Gaussian noise ``eps[K, H, A] ~ N(0, variance)``, optionally smoothed by the
   autoregressive filter of the authors' code, ``eps_t <- b0 eps_t + b1 eps_{t-1} + b2 eps_{t-2}``
   applied recursively for t >= 2 (so the first two steps keep their full variance);
2. particles ``a_k = clip(mean + eps_k, low, high)``; optionally one extra particle of all-zero actions;
3. roll each particle out on the (biased) model: states s_0..s_H, costs c_i = c(s_i, a_i);
4. learned values q_i = Qhat(s_i, a_i) for i < H and the terminal q_H = Qhat(s_H, a_{H-1}):
   **the terminal action is the last planned action repeated**, so a horizon-H plan has H model
   steps, H costs and H+1 values, and with lambda = 1, Qhat = 0 it is plain H-step MPPI;
5. score ``S_k = blended_q(c^k, q^k, gamma, lambda)`` (eq. 10, see ``mpqjax.blend``); with a
   ``q_fn`` that returns an ``adaptive_lambda.QEstimate``, lambda is one per horizon step, from
   the errors of the model and of Q along the current plan (``adaptive_lambda``);
6. weights ``w = softmax(-(S - min S) / beta)``; mean update
   ``mean <- (1 - alpha) mean + alpha sum_k w_k a_k``.

After the last iteration the action is ``mean[0]`` and the new warm start is the mean shifted by
one step with the default action (zero) appended. The value of the current state, used for the
Q-learning targets, is the soft-min (free energy) ``-beta log mean_k exp(-S_k / beta)`` of the last
iteration's particles (as the authors' code), or the weighted mean ``sum_k w_k S_k``
(``value_mode="mean"``).

The dynamics are any pure function ``step_fn(model, state, action) -> (next_state, cost)`` where
``cost = c(state, action)``; the learned value is any ``q_fn(model, state, action) -> scalar``. MJX is
one such dynamics (``mpqjax.envs``); a user's own pure-JAX model is another. A ``step_fn`` may also
offer a whole-horizon rollout (``Dynamics``): the planner then calls it once per particle instead
of scanning ``step_fn``, which is how C MuJoCo runs one host call per planned horizon
(``mpqjax.c_physics``).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple, Optional

import chex
import jax
import jax.numpy as jnp
import numpy as np

from mpqjax import adaptive_lambda
from mpqjax.blend import blended_q
from mpqjax.validate import check_positive_ints, check_range

StepFn = Callable[[Any, Any, jax.Array], tuple[Any, jax.Array]]
QFn = Callable[[Any, Any, jax.Array], jax.Array]

VALUE_MODES = ("softmin", "mean")


@dataclasses.dataclass(frozen=True, eq=False)
class Dynamics:
    """A ``step_fn`` with a whole-horizon fast path.

    Attributes:
      step: ``(model, s, a) -> (s', c(s, a))``; calling the object calls it.
      rollout: ``(model, s_0, actions [H, A]) -> (states s_0..s_H [H + 1, ...], costs [H])``,
        equal to H calls of ``step`` (e.g. one batched host call to C MuJoCo under ``vmap``).
    """

    step: StepFn
    rollout: Callable[[Any, Any, jax.Array], tuple[Any, jax.Array]]

    def __call__(self, model, state, action):
        return self.step(model, state, action)


def planner_dynamics(env: Any) -> StepFn:
    """What to plan with on ``env``: its ``dynamics`` (a ``Dynamics`` when the task has a
    whole-horizon fast path, e.g. ``physics="c"``), else its ``step``."""
    return getattr(env, "dynamics", env.step)


@dataclasses.dataclass(frozen=True)
class MPPIConfig:
    """Static sizes and switches of the planner (hashable: changing one recompiles).

    Attributes:
      horizon: H, planned steps.
      num_particles: K, sampled action sequences per iteration.
      action_dim: A.
      iterations: MPPI iterations per real step (the paper uses 1).
      zero_particle: add one extra particle with the all-zero action sequence (K + 1 in all).
      value_mode: "softmin" (free energy) or "mean" (weighted mean of S) for the state value.
      particle_axis: name of a ``jax.shard_map`` mesh axis to split the particles over (see
        ``mpqjax.sharding``): every device samples the same K particles, rolls out and scores
        its contiguous share, and one ``psum`` assembles the K scores, so the plan is the
        unsplit one (to float rounding: XLA may fuse the two programs differently). None: all
        particles on the current device.
    """

    horizon: int = 32
    num_particles: int = 60
    action_dim: int = 1
    iterations: int = 1
    zero_particle: bool = False
    value_mode: str = "softmin"
    particle_axis: Optional[str] = None

    def __post_init__(self):
        check_positive_ints("MPPIConfig", self,
                            ("horizon", "num_particles", "action_dim", "iterations"))
        if self.value_mode not in VALUE_MODES:
            raise ValueError(f"MPPIConfig.value_mode must be one of {VALUE_MODES}, "
                             f"got {self.value_mode!r}")


class MPPIParams(NamedTuple):
    """Traced float settings of the planner (vmappable; changing one does not recompile).

    Attributes:
      variance: [] or [A] diagonal variance of the sampling noise.
      temperature: [] beta of the softmax weights.
      step_size: [] alpha of the mean update.
      filter_coeffs: [3] (b0, b1, b2) of the autoregressive noise filter; (1, 0, 0) is none.
      discount: [] gamma.
      lambda_: [] blending lambda; 1 with ``q_fn=None`` is plain MPPI.
      action_low: [A] lower actuator bound.
      action_high: [A] upper actuator bound.
    """

    variance: jax.Array
    temperature: jax.Array
    step_size: jax.Array
    filter_coeffs: jax.Array
    discount: jax.Array
    lambda_: jax.Array
    action_low: jax.Array
    action_high: jax.Array


def make_params(action_dim: int, *, variance=0.45, temperature=0.1, step_size=1.0,
                filter_coeffs=(1.0, 0.0, 0.0), discount=0.99, lambda_=1.0,
                action_low=-1.0, action_high=1.0) -> MPPIParams:
    """Builds ``MPPIParams`` from Python or JAX scalars (defaults: the paper's cartpole table).

    Concrete values are range-checked (ValueError naming the field); traced ones are not.
    """
    check_range("variance", variance, low=0.0, low_open=True)
    check_range("temperature", temperature, low=0.0, low_open=True)
    check_range("step_size", step_size, low=0.0, high=1.0, low_open=True)
    check_range("discount", discount, low=0.0, high=1.0)
    check_range("lambda_", lambda_, low=0.0, high=1.0)
    if not isinstance(filter_coeffs, jax.core.Tracer) and np.shape(filter_coeffs) != (3,):
        raise ValueError(f"filter_coeffs must have 3 entries (b0, b1, b2), got {filter_coeffs!r}")
    if not any(isinstance(x, jax.core.Tracer) for x in (action_low, action_high)):
        if bool(np.any(np.asarray(action_low) > np.asarray(action_high))):
            raise ValueError(f"action_low must be <= action_high, got {action_low} > {action_high}")
    f32 = jnp.float32
    return MPPIParams(
        variance=jnp.asarray(variance, f32),
        temperature=jnp.asarray(temperature, f32),
        step_size=jnp.asarray(step_size, f32),
        filter_coeffs=jnp.asarray(filter_coeffs, f32),
        discount=jnp.asarray(discount, f32),
        lambda_=jnp.asarray(lambda_, f32),
        action_low=jnp.broadcast_to(jnp.asarray(action_low, f32), (action_dim,)),
        action_high=jnp.broadcast_to(jnp.asarray(action_high, f32), (action_dim,)),
    )


class MPPIState(NamedTuple):
    """Warm start of the planner. mean: [H, A]."""

    mean: jax.Array


class MPPIInfo(NamedTuple):
    """Diagnostics of one planning step (of its last iteration).

    Attributes:
      value: [] value estimate V(s) of the current state (soft-min or weighted mean of S).
      ess: [] effective sample size 1 / sum_k w_k^2 of the weights, in [1, K].
      min_cost: [] best particle's blended Q (over finite scores).
      mean_cost: [] average particle's blended Q (over finite scores).
      invalid: [] particles whose score was NaN or inf (they got weight zero).
      all_invalid: [] True if no particle was finite: the mean was kept, value is NaN.
    """

    value: jax.Array
    ess: jax.Array
    min_cost: jax.Array
    mean_cost: jax.Array
    invalid: jax.Array
    all_invalid: jax.Array


def init(config: MPPIConfig) -> MPPIState:
    """Zero warm start. Returns MPPIState with mean [H, A]."""
    return MPPIState(mean=jnp.zeros((config.horizon, config.action_dim), jnp.float32))


def filter_noise(eps: jax.Array, coeffs: jax.Array) -> jax.Array:
    """Autoregressive smoothing of sampled noise along the horizon.

    ``eps_t <- b0 eps_t + b1 eps_{t-1} + b2 eps_{t-2}`` for t >= 2, recursively (the previous
    entries are already filtered), as the authors' MPPI does; eps_0 and eps_1 are left unchanged.

    Args:
      eps: [K, H, A] raw noise.
      coeffs: [3] (b0, b1, b2).
    Returns:
      [K, H, A] filtered noise.
    """
    chex.assert_rank(eps, 3)
    chex.assert_shape(coeffs, (3,))
    horizon = eps.shape[1]
    if horizon <= 2:
        return eps
    seq = jnp.swapaxes(eps, 0, 1)  # [H, K, A]

    def body(carry, e_t):
        prev1, prev2 = carry
        out = coeffs[0] * e_t + coeffs[1] * prev1 + coeffs[2] * prev2
        return (out, prev1), out

    _, rest = jax.lax.scan(body, (seq[1], seq[0]), seq[2:])
    return jnp.swapaxes(jnp.concatenate([seq[:2], rest], axis=0), 0, 1)


def rollout(model: Any, state: Any, actions: jax.Array, step_fn: StepFn,
            q_fn: Optional[QFn]) -> tuple[jax.Array, jax.Array]:
    """Rolls one action sequence out on ``model`` from ``state``.

    Args:
      model: dynamics model pytree (e.g. an ``mjx.Model``), passed to ``step_fn``.
      state: initial state pytree s_0.
      actions: [H, A] actions a_0..a_{H-1}.
      step_fn: ``(model, s, a) -> (s', c(s, a))``, or a ``Dynamics`` (its ``rollout`` is used).
      q_fn: ``(model, s, a) -> Qhat(s, a)``, or None for Qhat = 0 (plain MPC).
    Returns:
      costs [H] = c_0..c_{H-1} and values [H+1] = q_0..q_H with q_H = Qhat(s_H, a_{H-1}) (an
      ``adaptive_lambda.QEstimate`` of [H+1] leaves where ``q_fn`` returns one).
    """
    if isinstance(step_fn, Dynamics):
        all_states, costs = step_fn.rollout(model, state, actions)
    else:
        def body(s, a):
            s_next, c = step_fn(model, s, a)
            return s_next, (s, c)

        last, (states, costs) = jax.lax.scan(body, state, actions)
        all_states = None if q_fn is None else jax.tree.map(
            lambda xs, x: jnp.concatenate([xs, x[None]], axis=0), states, last)
    if q_fn is None:
        return costs, jnp.zeros((actions.shape[0] + 1,), costs.dtype)
    # All H + 1 Q evaluations as one batched call after the physics, not one per scan step.
    all_actions = jnp.concatenate([actions, actions[-1:]], axis=0)
    q = jax.vmap(q_fn, in_axes=(None, 0, 0))(model, all_states, all_actions)
    return costs, jax.tree.map(lambda x: x.astype(costs.dtype), q)


def _score_particles(score: Callable[[jax.Array, Any], jax.Array], actions: jax.Array,
                     state: Any, axis: Optional[str], per_particle: bool) -> jax.Array:
    """``vmap(score)(actions, state)`` for actions [N, H, A] -> [N], optionally split over mesh
    ``axis``. ``per_particle``: ``state`` is handed to ``vmap`` broadcast to every particle rather
    than shared: each particle's rollout is a ``lax.scan`` whose carry becomes per-particle after
    one step, and a carry that starts shared makes scan's batching rule batch the whole body (the
    model's step included) twice. The broadcast is the one that rule inserts, so the program is
    the same; only its tracing is cheaper.

    Split: device i of n scores particles [i m, (i + 1) m) with m = ceil(N / n) (the last share is
    padded with copies of particle 0, whose scores are dropped) and writes them into zeros [n m];
    the psum of those adds only zeros to each score, so it is exact and leaves the scores
    replicated on every device.
    """
    def scores_of(a):
        if not per_particle:
            return jax.vmap(score, in_axes=(0, None))(a, state)
        n = a.shape[0]
        return jax.vmap(score)(a, jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape),
                                               state))

    if axis is None:
        return scores_of(actions)
    n = jax.lax.axis_size(axis)
    total = actions.shape[0]
    share = -(-total // n)
    if share * n > total:
        pad = jnp.broadcast_to(actions[:1], (share * n - total,) + actions.shape[1:])
        actions = jnp.concatenate([actions, pad], axis=0)
    start = jax.lax.axis_index(axis) * share
    mine = scores_of(jax.lax.dynamic_slice_in_dim(actions, start, share))
    placed = jax.lax.dynamic_update_slice_in_dim(jnp.zeros((share * n,), mine.dtype), mine, start, 0)
    return jax.lax.psum(placed, axis)[:total]


def weights(scores: jax.Array, temperature: jax.Array) -> jax.Array:
    """MPPI weights softmax(-(S - min S) / beta). scores: [K] -> [K], summing to one.

    Particles whose score is NaN or +-inf get weight zero (a rollout that blew up says nothing
    about the cost landscape); the min is taken over the finite scores. If no score is finite,
    every weight is zero and the caller keeps its mean.
    """
    valid = jnp.isfinite(scores)
    s_min = jnp.min(jnp.where(valid, scores, jnp.inf))
    logits = jnp.where(valid, -(scores - s_min) / temperature, -jnp.inf)
    w = jnp.exp(logits - jnp.max(jnp.where(valid, logits, 0.0)))
    total = jnp.sum(w)
    return jnp.where(total > 0, w / jnp.where(total > 0, total, 1.0), 0.0)


def soft_min(scores: jax.Array, temperature: jax.Array) -> jax.Array:
    """Free energy -beta log mean_k exp(-S_k / beta) over the finite scores, computed stably
    around their min. [K] -> []; NaN if no score is finite."""
    valid = jnp.isfinite(scores)
    s_min = jnp.min(jnp.where(valid, scores, jnp.inf))
    shifted = jnp.where(valid, -(scores - s_min) / temperature, -jnp.inf)
    count = jnp.sum(valid)
    value = s_min - temperature * (jax.nn.logsumexp(shifted) - jnp.log(jnp.maximum(count, 1)))
    return jnp.where(count > 0, value, jnp.nan)


def plan(key: chex.PRNGKey, config: MPPIConfig, params: MPPIParams, mppi_state: MPPIState,
         model: Any, state: Any, step_fn: StepFn,
         q_fn: Optional[QFn] = None) -> tuple[jax.Array, MPPIState, MPPIInfo]:
    """One MPPI planning step from ``state`` on ``model`` (``config.iterations`` iterations).

    Args:
      key: PRNG key, consumed.
      config: static sizes.
      params: traced settings (variance, beta, alpha, filter, gamma, lambda, bounds).
      mppi_state: warm start, mean [H, A].
      model: the planner's (biased) model pytree.
      state: current state pytree.
      step_fn: ``(model, s, a) -> (s', c(s, a))``.
      q_fn: ``(model, s, a) -> Qhat(s, a)`` or None (Qhat = 0); or ``-> QEstimate`` (Q and its
        and the model's error variances): then every particle blends with one λ per horizon
        step, ``adaptive_lambda.lambdas`` of the errors along the current plan (the warm-start
        mean rolled out), and ``params.lambda_`` is not used.
    Returns:
      action [A] = updated mean[0]; the shifted warm start for the next step; ``MPPIInfo``.
    """
    horizon, num, adim = config.horizon, config.num_particles, config.action_dim
    chex.assert_shape(mppi_state.mean, (horizon, adim))
    chex.assert_shape(params.action_low, (adim,))
    chex.assert_shape(params.action_high, (adim,))
    std = jnp.sqrt(jnp.broadcast_to(params.variance, (adim,)))

    if config.particle_axis is not None:
        try:
            jax.lax.axis_size(config.particle_axis)
        except NameError:
            raise ValueError(
                f"MPPIConfig.particle_axis={config.particle_axis!r}: plan must run inside "
                "jax.shard_map over a mesh with that axis (see mpqjax.sharding)") from None
        # Each device's rollouts differ, so the scan carry that starts from the (replicated)
        # state must be typed as varying over the axis for shard_map's checks.
        state = jax.tree.map(lambda x: jax.lax.pcast(x, (config.particle_axis,), to="varying"),
                             state)

    adaptive = adaptive_lambda.is_adaptive(q_fn, model, state, adim, mppi_state.mean.dtype)

    def score(actions, s, lam):
        costs, q = rollout(model, s, actions, step_fn, q_fn)
        if adaptive:
            return blended_q(costs, q.q, params.discount, lam)
        return blended_q(costs, q, params.discount, lam)

    def iteration(mean, k):
        lam = params.lambda_
        if adaptive:
            # λ_i per horizon step from the errors along the current plan (the warm-start mean),
            # shared by every particle: per-particle weights would let a particle hide its costs
            # by visiting states where the model is believed wrong, so scores would not compare
            _, est = rollout(model, state, jnp.clip(mean, params.action_low, params.action_high),
                             step_fn, q_fn)
            lam = adaptive_lambda.lambdas(est.log_var_q, est.log_var_m[:-1], params.discount)
        eps = jax.random.normal(k, (num, horizon, adim), mean.dtype) * std
        eps = filter_noise(eps, params.filter_coeffs)
        actions = jnp.clip(mean[None] + eps, params.action_low, params.action_high)
        if config.zero_particle:
            zero = jnp.clip(jnp.zeros((1, horizon, adim), mean.dtype),
                            params.action_low, params.action_high)
            actions = jnp.concatenate([actions, zero], axis=0)
        # a whole-horizon Dynamics (a host call) takes the shared state as it is
        scores = _score_particles(lambda a, s: score(a, s, lam), actions, state,
                                  config.particle_axis, not isinstance(step_fn, Dynamics))
        w = weights(scores, params.temperature)
        new_mean = ((1.0 - params.step_size) * mean
                    + params.step_size * jnp.tensordot(w, actions, axes=1))
        # No finite particle: keep the mean rather than collapse it to zero.
        new_mean = jnp.where(jnp.any(jnp.isfinite(scores)), new_mean, mean)
        return new_mean, (scores, w)

    keys = jax.random.split(key, config.iterations)
    mean, (scores, w) = jax.lax.scan(iteration, mppi_state.mean, keys)
    scores, w = scores[-1], w[-1]
    valid = jnp.isfinite(scores)
    n_valid = jnp.sum(valid)
    if config.value_mode == "softmin":
        value = soft_min(scores, params.temperature)
    else:
        value = jnp.where(n_valid > 0, jnp.dot(w, jnp.where(valid, scores, 0.0)), jnp.nan)
    finite = jnp.where(valid, scores, 0.0)
    info = MPPIInfo(
        value=value, ess=1.0 / jnp.maximum(jnp.sum(w ** 2), 1e-30),
        min_cost=jnp.min(jnp.where(valid, scores, jnp.inf)),
        mean_cost=jnp.sum(finite) / jnp.maximum(n_valid, 1),
        invalid=scores.shape[0] - n_valid, all_invalid=n_valid == 0)
    return mean[0], shift(MPPIState(mean)), info


def shift(mppi_state: MPPIState) -> MPPIState:
    """Warm start for the next real step: drop mean[0], append the default (zero) action."""
    mean = mppi_state.mean
    return MPPIState(jnp.concatenate([mean[1:], jnp.zeros_like(mean[:1])], axis=0))
