"""The MPQ(lambda) learning loop (paper Alg. 1 with its practical modification), as pure JAX.

One training step at real time t, state s_t:

1. lam_t from the schedule (``mpqjax.schedule``);
2. MPPI on the *biased* model, particles scored by the blended Q (eq. 11): action a_t, value V(s_t);
3. practical modification (paper sec. 4, used in all its experiments): V(s_t) is also the target of
   the previous transition, ``y_{t-1} = c_{t-1} + gamma V(s_t)``, which enters the FIFO buffer.
   Episodes end by a time limit, so the last transition of an episode has no planned successor
   and is not stored (one transition in ``episode_length``);
4. a_t is executed in the *true* world: c_t = c(s_t, a_t), s_{t+1};
5. ``updates_per_step`` Adam steps on ``(y - Qhat(s, a))^2`` (eq. 12) over minibatches, once the buffer
   holds a batch.

With ``normalize_obs=True`` Qhat reads each observation standardised by the running mean and
standard deviation of every true-world observation seen so far (Brax's ``running_statistics``,
updated once per real step before planning, frozen during validation); the buffer keeps raw
observations, normalised with the current statistics whenever Qhat reads them.

With ``exact_targets=True`` the buffer keeps (s, a, c, s', warm start at s') instead and every
minibatch target is recomputed as in Alg. 1 line 10, ``y = c + gamma min_phi Q^lam(s', .)``, by
running the planner from each s' with the current Qhat and lambda (B times the planning cost).

With ``lambda_rule="adaptive"`` (not in the paper: its closing question) there is no λ_t: Qhat
is an ensemble of ``ensemble`` bootstrap heads and an error network learns, from the buffer's
real transitions, Q's residual and the biased model's one-step error in value units
(``mpqjax.model_error``; each real step also steps the biased model from the same (s, a) for
it); the planner blends each particle with λ_i = σ_Q² / (σ_Q² + σ_M² + γ² V_{i+1}) per horizon
step (``mpqjax.adaptive_lambda``). Until the buffer is first full, λ = 1 (the paper's start).

``make_train(env, config)`` returns a ``Trainer`` of pure functions; callers jit them. Static sizes
live in ``TrainConfig``; every float lives in ``HParams`` (traced), so a sweep over lambda, bias, beta
or the learning rate is one compile and can be vmapped, as can the training seed (``init``'s key).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple, Optional

import chex
import jax
import jax.numpy as jnp

from mpqjax.mjx_patch import import_mjx

import_mjx()  # brax imports MJX: first our quiet import (no warp line on stdout)
from brax.training.acme import running_statistics  # noqa: E402

from mpqjax import adaptive_lambda
from mpqjax import buffer as replay
from mpqjax import evaluate as evaluation
from mpqjax import model_error
from mpqjax import mppi
from mpqjax import q_ensemble
from mpqjax import q_network
from mpqjax import schedule
from mpqjax import task as task_interface
from mpqjax.validate import check_positive_ints, check_range


LAMBDA_RULES = ("schedule", "adaptive")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Static part of a run (hashable; a change recompiles).

    Attributes:
      mppi: planner sizes.
      q_hidden: hidden widths of Qhat (paper: 2 x 100).
      buffer_size: FIFO capacity (paper: 1500 cartpole, 3000 otherwise).
      batch_size: minibatch size (paper: 64).
      updates_per_step: Adam steps per real step.
      total_steps: T, training steps (also fixes the lambda decay rate).
      eval_every: training steps between validations.
      eval_episodes: N_eval fixed validation starts.
      episode_length: steps per training and validation episode.
      use_q: False gives plain MPPI (Qhat = 0, lambda = 1): the baselines.
      exact_targets: recompute targets by planning from each sampled s' (Alg. 1) instead of
        storing the planner's value (the practical modification).
      normalize_obs: Qhat's input standardised by running observation statistics (module
        docstring); off in the paper.
      lambda_rule: "schedule" (the paper: λ_t from ``mpqjax.schedule``) or "adaptive" (λ per
        particle and horizon step from the errors of Q and of the model, module docstring).
      ensemble: E, Q-heads of a ``q_ensemble.QEnsemble`` (bootstrap-trained; the planner's Q is
        their mean). 1 with the schedule is the paper's single network.
      pessimistic_q: the planner's Q is the heads' largest cost-to-go instead of their mean
        (``q_ensemble.pessimistic``, TD3's clipped double Q; not in the paper). Needs E >= 2 and
        the schedule (the adaptive λ reads the mean and the spread).
      clip_q: the planner's Q clipped to the range of the targets in the buffer
        (``target_range``; not in the paper). Needs the stored targets and the schedule.
    """

    mppi: mppi.MPPIConfig
    q_hidden: tuple[int, ...] = (100, 100)
    buffer_size: int = 1500
    batch_size: int = 64
    updates_per_step: int = 1
    total_steps: int = 100_000
    eval_every: int = 4000
    eval_episodes: int = 30
    episode_length: int = 100
    use_q: bool = True
    exact_targets: bool = False
    normalize_obs: bool = False
    lambda_rule: str = "schedule"
    ensemble: int = 1
    pessimistic_q: bool = False
    clip_q: bool = False

    def __post_init__(self):
        check_positive_ints("TrainConfig", self, (
            "buffer_size", "batch_size", "updates_per_step", "total_steps", "eval_every",
            "eval_episodes", "episode_length", "ensemble"))
        if self.lambda_rule not in LAMBDA_RULES:
            raise ValueError(f"TrainConfig.lambda_rule must be one of {LAMBDA_RULES}, got "
                             f"{self.lambda_rule!r}")
        if self.lambda_rule == "adaptive" and self.exact_targets:
            raise ValueError("TrainConfig: the adaptive lambda_rule stores the planner's targets "
                             "(the practical modification); exact_targets is not supported with it")
        if self.pessimistic_q and (self.ensemble < 2 or self.lambda_rule == "adaptive"):
            raise ValueError("TrainConfig: pessimistic_q needs ensemble >= 2 (a max over one "
                             "head is the head) and the schedule's λ (the adaptive rule reads "
                             "the heads' mean and spread)")
        if self.clip_q and (self.exact_targets or self.lambda_rule == "adaptive"):
            raise ValueError("TrainConfig: clip_q needs the stored targets (not exact_targets) "
                             "and the schedule's λ")
        if any((not isinstance(w, int)) or w < 1 for w in self.q_hidden):
            raise ValueError(f"TrainConfig.q_hidden must be positive integers, got {self.q_hidden}")
        if self.buffer_size < self.batch_size:
            raise ValueError(f"TrainConfig.buffer_size ({self.buffer_size}) must be >= batch_size "
                             f"({self.batch_size})")
        if self.total_steps % self.eval_every:
            raise ValueError(f"TrainConfig.total_steps ({self.total_steps}) must be a multiple of "
                             f"eval_every ({self.eval_every})")

    @property
    def num_blocks(self) -> int:
        """Training blocks of ``eval_every`` steps, each followed by a validation."""
        return self.total_steps // self.eval_every


def target_range(buffer: replay.Buffer) -> tuple[jax.Array, jax.Array]:
    """(lowest, highest) Q target the buffer holds ([], []); (-inf, inf) while it is empty.

    Why ``clip_q`` plans with Qhat clipped to it: a target is y = c + γ V(s') with V a soft-min
    over particles of λ-blends of model costs and Qhat (eqs. 8-10), so with Qhat inside
    [lo, hi] every new target lies in [c_min (1 - γ^{H+1}) / (1 - γ) + γ^{H+1} lo, the same with
    c_max and hi] (c_min, c_max: the task's per-step cost bounds; the soft-min is at least the
    particles' min, and each n-step return in the blend is at least c_min (1 - γ^n) / (1 - γ) +
    γ^n lo): the range can only move toward [c_min, c_max] / (1 - γ), the returns' own bounds,
    and never past them. Unclipped, Qhat's extrapolation at the plans' end states,
    outside its data, is what the soft-min picks when it is optimistic, and each target feeds it
    back (docs/playground.md, cartpole balance). No bound of the task's costs is needed."""
    valid = jnp.arange(replay.capacity(buffer)) < buffer.size
    target = buffer.data.target
    empty = buffer.size == 0
    return (jnp.where(empty, -jnp.inf, jnp.min(jnp.where(valid, target, jnp.inf))),
            jnp.where(empty, jnp.inf, jnp.max(jnp.where(valid, target, -jnp.inf))))


class HParams(NamedTuple):
    """Traced floats of a run (all scalars except filter_coeffs [3]). ``bias`` is what the
    task's ``make_models(nominal, bias)`` takes: the paper's scalar b, or any pytree of floats
    (``mpqjax.task.with_model_error``)."""

    lambda_0: jax.Array
    lambda_final: jax.Array
    discount: jax.Array
    temperature: jax.Array
    variance: jax.Array
    step_size: jax.Array
    filter_coeffs: jax.Array
    learning_rate: jax.Array
    bias: jax.Array


def make_hparams(*, lambda_0=1.0, lambda_final=0.75, discount=0.99, temperature=0.1,
                 variance=0.45, step_size=1.0, filter_coeffs=(1.0, 0.0, 0.0), learning_rate=1e-3,
                 bias=-0.5, env: Any = None) -> HParams:
    """HParams from Python numbers (defaults: the paper's cartpole), range-checked.

    A scalar bias factor is checked against ``env.bias_range`` when ``env`` is given (each task
    says what b means), else against (-1, inf) (masses x (1 + b) stay positive); a pytree of
    parameters (a ``task.with_model_error`` task's) is passed on as float32 arrays, unchecked.
    Raises ValueError naming the field and its allowed range.
    """
    check = check_range
    check("lambda_0", lambda_0, 0.0, 1.0)
    check("lambda_final", lambda_final, 0.0, 1.0)
    check("discount", discount, 0.0, 1.0)
    check("step_size", step_size, 0.0, 1.0, low_open=True)
    check("temperature", temperature, 0.0, low_open=True)
    check("variance", variance, 0.0, low_open=True)
    check("learning_rate", learning_rate, 0.0, low_open=True)
    scalar = jax.tree_util.treedef_is_leaf(jax.tree_util.tree_structure(bias))
    if scalar and env is None:
        check("bias", bias, -1.0, low_open=True)
    elif scalar and hasattr(env, "bias_range"):
        low, high = env.bias_range
        check("bias", bias, low, high, low_open=not env.bias_low_inclusive)
    if len(tuple(filter_coeffs)) != 3:
        raise ValueError(f"filter_coeffs must have 3 entries (b0, b1, b2), got {filter_coeffs}")
    if float(lambda_final) > float(lambda_0):
        raise ValueError(f"lambda_final ({lambda_final}) must be <= lambda_0 ({lambda_0})")
    if float(lambda_final) == 0.0 and float(lambda_0) > 0.0:
        raise ValueError("lambda_final must be > 0 when lambda_0 > 0 (the decay "
                         "lam_0 / (1 + kappa sqrt(t)) never reaches 0)")
    f32 = jnp.float32
    return HParams(*(jnp.asarray(v, f32) for v in (
        lambda_0, lambda_final, discount, temperature, variance, step_size, filter_coeffs,
        learning_rate)), jax.tree.map(lambda v: jnp.asarray(v, f32), bias))


class Transition(NamedTuple):
    """One buffer row. next_state / next_mean are None unless exact targets are on; the last four
    (what the model-error targets need: s' and a' as the world went on, the biased model's ĉ
    and ŝ' from the same (s, a)) are None unless the adaptive λ is on."""

    obs: jax.Array
    action: jax.Array
    target: jax.Array
    cost: jax.Array
    next_state: Any = None
    next_mean: Any = None
    next_obs: Any = None
    next_action: Any = None
    model_cost: Any = None
    model_next_obs: Any = None


class Pending(NamedTuple):
    """The last transition, waiting for V(s_{t+1}) to become its target (and, with the adaptive
    λ, the biased model's prediction from the same (s, a))."""

    obs: jax.Array
    action: jax.Array
    cost: jax.Array
    valid: jax.Array
    model_cost: Any = None
    model_next_obs: Any = None


class TrainState(NamedTuple):
    """Everything a run carries between steps (one training seed). ``obs_stats``: Brax's
    ``RunningStatisticsState`` of the observations with ``normalize_obs``, else None; ``err``:
    the error network's parameters and Adam state with the adaptive λ, else None."""

    key: jax.Array
    q: q_network.QTrainState
    buffer: replay.Buffer
    env_state: Any
    plan_state: mppi.MPPIState
    pending: Pending
    episode_step: jax.Array
    step: jax.Array
    obs_stats: Any = None
    err: Any = None


class StepMetrics(NamedTuple):
    """Per-step diagnostics; ``train_block`` reports their mean and max over a block.

    loss: Q regression loss; lambda_: lambda used (adaptive: the one-step inverse-variance
    weight at (s_t, a_t), what λ_0 would be with a horizon of one); value: planner's V(s_t);
    ess: weights' effective sample size; cost: c(s_t, a_t) in the true world; target_abs: max |y| of the
    minibatch; invalid: particles with a non-finite score; all_invalid: 1 if none was finite
    (the mean was kept and no target stored). In a block's max, ``cost`` is max |c|.
    """

    loss: jax.Array
    lambda_: jax.Array
    value: jax.Array
    ess: jax.Array
    cost: jax.Array
    target_abs: jax.Array
    invalid: jax.Array
    all_invalid: jax.Array


class BlockMetrics(NamedTuple):
    """A block's step metrics (mean and max over its steps), then the validation that ends it."""

    train: StepMetrics
    train_max: StepMetrics
    eval_reward: jax.Array  # [E]
    eval_success: jax.Array  # [E] bool (all False for a task without a success criterion)
    eval_lambda: jax.Array  # []
    eval_ess: jax.Array  # [E] the planner's mean effective sample size over each episode
    step: jax.Array  # [] env steps taken when validating
    # [4] λ at the validation's states: mean, 10th, 50th and 90th percentile over every (s_t,
    # a_t) of its episodes; the adaptive rule's one-step λ there (``adaptive_lambda.one_step``),
    # or the frozen λ_t four times under the schedule
    eval_lambda_states: jax.Array


def diverged(metrics: BlockMetrics, discount: float, factor: float = 10.0,
             cost_floor: float = 1e-6) -> Optional[str]:
    """Host-side check of a block (one seed, or a batch of seeds): why Qhat diverged, or None.

    Divergence is a non-finite loss, target or validation reward, or a target beyond ``factor``
    times the largest discounted return the costs seen could produce, max |c| / (1 - gamma),
    with |c| at least ``cost_floor`` (a task's cost scale, ``Env.cost_scale``: where the first
    costs are near 0, the Q-network's initial outputs alone would pass a bound from them).
    """
    import numpy as np

    loss = np.asarray(metrics.train.loss)
    target = np.asarray(metrics.train_max.target_abs)
    cost = np.asarray(metrics.train_max.cost)
    reward = np.asarray(metrics.eval_reward)
    if not np.all(np.isfinite(loss)):
        return f"the Q loss is not finite ({loss.tolist()})"
    if not np.all(np.isfinite(target)):
        return "a Q target is not finite"
    if not np.all(np.isfinite(reward)):
        return "a validation reward is not finite"
    bound = factor * np.maximum(np.abs(cost), cost_floor) / max(1.0 - float(discount), 1e-6)
    if np.any(target > bound):
        return (f"|Q target| reached {float(np.max(target)):.3g}, beyond {factor:g} x max |cost| / "
                f"(1 - gamma) = {float(np.min(bound)):.3g}")
    return None


@dataclasses.dataclass(frozen=True)
class Trainer:
    """Pure functions of one MPQ(lambda) (or plain MPPI) run. Callers jit and vmap them."""

    env: Any
    config: TrainConfig

    @property
    def adaptive(self) -> bool:
        return self.config.lambda_rule == "adaptive" and self.config.use_q

    @property
    def heads(self) -> bool:
        """Whether Qhat is a ``QEnsemble`` (E > 1, or the adaptive λ, which reads its spread)."""
        return self.config.ensemble > 1 or self.adaptive

    @property
    def network(self) -> Any:
        if self.heads:
            return q_ensemble.QEnsemble(hidden=self.config.q_hidden,
                                        ensemble=self.config.ensemble)
        return q_network.QNetwork(hidden=self.config.q_hidden)

    @property
    def error_network(self) -> q_network.QNetwork:
        return model_error.error_network(self.config.q_hidden)

    # ----------------------------------------------------------------- pieces
    def models(self, hparams: HParams) -> tuple[Any, Any]:
        """(true, biased) models; the nominal model is a compile-time constant, only the biased
        fields are traced."""
        return self.env.make_models(self.env.nominal_model(), hparams.bias)

    def lambda_at(self, step: jax.Array, hparams: HParams) -> jax.Array:
        if not self.config.use_q:
            return jnp.ones((), jnp.float32)
        return schedule.lambda_at(step, hparams.lambda_0, hparams.lambda_final,
                                  self.config.total_steps)

    def mppi_params(self, hparams: HParams, lambda_: jax.Array) -> mppi.MPPIParams:
        return mppi.make_params(
            self.env.action_dim, variance=hparams.variance, temperature=hparams.temperature,
            step_size=hparams.step_size, filter_coeffs=hparams.filter_coeffs,
            discount=hparams.discount, lambda_=lambda_, action_low=self.env.action_low,
            action_high=self.env.action_high)

    def normalize(self, obs: jax.Array, obs_stats: Any) -> jax.Array:
        """Qhat's input: obs [..., O] as is, or standardised by ``obs_stats`` (normalize_obs)."""
        if obs_stats is None:
            return obs
        return running_statistics.normalize(obs, obs_stats)

    def q_value(self, q_params: Any, obs: jax.Array, action: jax.Array) -> jax.Array:
        """The planner's Qhat of (already normalised) obs [..., O], action [..., A] -> [...]: the
        network's, or the heads' mean (``pessimistic_q``: their largest)."""
        values = self.network.apply(q_params, obs, action)
        if not self.heads:
            return values
        reduce = q_ensemble.pessimistic if self.config.pessimistic_q else q_ensemble.mean
        return reduce(values)

    def planner_q(self, state: TrainState) -> Any:
        """What ``q_fn`` plans with: Qhat's parameters (with ``clip_q``, and the buffer's
        ``target_range``), or with the adaptive λ (Qhat's, the error
        network's, and whether the rule has started: once the buffer was full; until then λ = 1,
        the paper's own start, while Q and the error network have seen too little)."""
        if not self.adaptive:
            return (state.q.params, target_range(state.buffer)) if self.config.clip_q \
                else state.q.params
        ready = state.buffer.size >= replay.capacity(state.buffer)
        return (state.q.params, state.err.params, ready)

    def q_fn(self, q_params: Any, obs_stats: Any = None) -> Optional[mppi.QFn]:
        """Qhat as the planner's ``(model, s, a) -> q``, or None for plain MPPI. With the adaptive
        λ (``q_params`` from ``planner_q``) it returns an ``adaptive_lambda.QEstimate``."""
        if not self.config.use_q:
            return None
        env = self.env
        if not self.adaptive and self.config.clip_q:
            params, (low, high) = q_params
            return lambda model, s, a: jnp.clip(self.q_value(
                params, self.normalize(env.observe(model, s), obs_stats), a), low, high)
        if not self.adaptive:
            return lambda model, s, a: self.q_value(
                q_params, self.normalize(env.observe(model, s), obs_stats), a)
        params, err_params, ready = q_params

        def estimate(model, s, a):
            x = self.normalize(env.observe(model, s), obs_stats)
            values = self.network.apply(params, x, a)
            log_res, log_m = model_error.log_variances(err_params, self.error_network, x, a)
            # σ_Q² = the heads' variance + the residual's square (log 0 = -inf for one head)
            log_q = jnp.logaddexp(jnp.log(jnp.var(values, axis=-1)), log_res)
            # not started: Q not trusted at all (+inf), so λ = 1 exactly along every particle
            return adaptive_lambda.QEstimate(q_ensemble.mean(values),
                                             jnp.where(ready, log_q, jnp.inf),
                                             jnp.where(ready, log_m, 0.0))
        return estimate

    # ----------------------------------------------------------------- API
    def init(self, key: chex.PRNGKey, hparams: HParams) -> TrainState:
        """Initial state of one run. key is consumed (it is the training seed)."""
        cfg, env = self.config, self.env
        k_q, k_env, k_run = jax.random.split(key, 3)
        true_model, _ = self.models(hparams)
        env_state = env.reset(k_env, true_model)
        init_q = q_ensemble.init if self.heads else q_network.init
        q = init_q(k_q, self.network, env.obs_dim, env.action_dim, hparams.learning_rate)
        obs = env.observe(true_model, env_state)
        action = jnp.zeros((env.action_dim,), jnp.float32)
        zero = jnp.zeros((), jnp.float32)
        err = None
        pending = Pending(obs, action, zero, jnp.array(False))
        if cfg.exact_targets:
            example = Transition(obs, action, zero, zero, env_state,
                                 mppi.init(cfg.mppi).mean)
        else:
            example = Transition(obs, action, zero, zero)
        if self.adaptive:
            # its own key, folded from the Q key: the schedule's runs draw exactly as before
            err = model_error.init(jax.random.fold_in(k_q, 1), self.error_network, env.obs_dim,
                                   env.action_dim, hparams.learning_rate)
            example = example._replace(next_obs=obs, next_action=action, model_cost=zero,
                                       model_next_obs=obs)
            pending = pending._replace(model_cost=zero, model_next_obs=obs)
        obs_stats = None
        if cfg.normalize_obs:
            obs_stats = running_statistics.init_state(
                jax.ShapeDtypeStruct((env.obs_dim,), jnp.float32))
        return TrainState(
            key=k_run, q=q, buffer=replay.init(example, cfg.buffer_size), env_state=env_state,
            plan_state=mppi.init(cfg.mppi), pending=pending,
            episode_step=jnp.zeros((), jnp.int32), step=jnp.zeros((), jnp.int32),
            obs_stats=obs_stats, err=err)

    def train_step(self, state: TrainState, hparams: HParams,
                   episode_end: Any = None) -> tuple[TrainState, StepMetrics]:
        """One real step: plan (biased model), store target, act (true world), update Qhat.

        ``episode_end``: None computes the next episode's start at every step and keeps it where
        the episode ends (under ``vmap`` the episode's end is batched, so a branch would run both
        sides anyway). ``train_steps`` passes an *unbatched* boolean from its own step index
        instead, and the start is computed under ``lax.cond`` at episode ends only: a
        Playground reset is an MJX forward pass with collisions, and the cheetah's settles for
        200 physics steps (about half of its training step's C MuJoCo time; docs/performance.md).
        """
        cfg, env = self.config, self.env
        true_model, biased_model = self.models(hparams)
        key, k_plan, k_reset, k_update = jax.random.split(state.key, 4)
        lam = self.lambda_at(state.step, hparams)
        params = self.mppi_params(hparams, lam)
        obs = env.observe(true_model, state.env_state)
        obs_stats = state.obs_stats
        if obs_stats is not None:
            obs_stats = running_statistics.update(obs_stats, obs)
        planner_q = self.planner_q(state)
        action, plan_state, info = mppi.plan(
            k_plan, cfg.mppi, params, state.plan_state, biased_model, state.env_state,
            mppi.planner_dynamics(env), self.q_fn(planner_q, obs_stats))
        next_env_state, cost = env.step(true_model, state.env_state, action)
        done = state.episode_step + 1 >= cfg.episode_length
        pending = Pending(obs, action, cost, jnp.logical_not(done))
        if self.adaptive:
            # the biased model's step from the same (s, a): its one-step error, once s' and a'
            # are known (next step), is the model-error network's target
            model_next, model_cost = env.step(biased_model, state.env_state, action)
            pending = pending._replace(model_cost=model_cost,
                                       model_next_obs=env.observe(biased_model, model_next))
            lam = adaptive_lambda.one_step(
                self.q_fn(planner_q, obs_stats)(biased_model, state.env_state, action))

        buffer = state.buffer
        if cfg.use_q and cfg.exact_targets:
            buffer = replay.add(buffer, Transition(obs, action, cost, cost, next_env_state,
                                                   plan_state.mean), jnp.isfinite(cost))
        elif cfg.use_q:
            p = state.pending
            target = p.cost + hparams.discount * info.value
            row = Transition(p.obs, p.action, target, p.cost)
            if self.adaptive:
                row = row._replace(next_obs=obs, next_action=action, model_cost=p.model_cost,
                                   model_next_obs=p.model_next_obs)
            # A non-finite value (every particle invalid) never becomes a target.
            buffer = replay.add(buffer, row, p.valid & jnp.isfinite(target))

        q_state, err_state = state.q, state.err
        loss = target_abs = jnp.zeros((), jnp.float32)
        if cfg.use_q:
            (q_state, err_state), loss, target_abs = self._update_q(
                k_update, (q_state, err_state), buffer, hparams, lam, obs_stats)

        # Time limit: start a new episode from a random state with a fresh warm start.
        if episode_end is None:
            reset_state = env.reset(k_reset, true_model)
        else:
            # A state whose episode ends where the caller's index says it does not (it was not
            # at an episode start when train_steps began) gets NaN, never a silent non-reset.
            poison = lambda: jax.tree.map(
                lambda x: jnp.full_like(x, jnp.nan) if jnp.issubdtype(x.dtype, jnp.inexact)
                else x, next_env_state)
            reset_state = jax.lax.cond(episode_end, lambda: env.reset(k_reset, true_model),
                                       poison)
        select = lambda a, b: jax.tree.map(lambda x, y: jnp.where(done, x, y), a, b)
        new_state = TrainState(
            key=key, q=q_state, buffer=buffer,
            env_state=select(reset_state, next_env_state),
            plan_state=select(mppi.init(cfg.mppi), plan_state),
            pending=pending,
            episode_step=jnp.where(done, 0, state.episode_step + 1),
            step=state.step + 1, obs_stats=obs_stats, err=err_state)
        return new_state, StepMetrics(loss, lam, info.value, info.ess, cost, target_abs,
                                      info.invalid.astype(jnp.float32),
                                      info.all_invalid.astype(jnp.float32))

    def _update_q(self, key, states, buffer, hparams, lam, obs_stats=None):
        """``updates_per_step`` Adam steps of Qhat (and, with the adaptive λ, of the error
        network on the same minibatches) once the buffer holds a batch. states: (Qhat's,
        the error network's or None)."""
        cfg = self.config

        def one_update(carry, k):
            q, err = carry
            k_sample, k_target = jax.random.split(k)
            batch = replay.sample(k_sample, buffer, cfg.batch_size)
            target = batch.target
            if cfg.exact_targets:
                target = batch.cost + hparams.discount * self._planned_values(
                    k_target, q.params, batch.next_state, batch.next_mean, hparams, lam,
                    obs_stats)
            x = self.normalize(batch.obs, obs_stats)
            if self.heads:
                # the bootstrap masks' key is folded from the target key: E = 1 with the
                # schedule never reaches here, so its draws are as before
                mask = q_ensemble.bootstrap_mask(jax.random.fold_in(k_target, 1), cfg.ensemble,
                                                 cfg.batch_size)
                q_new, loss = q_ensemble.update(q, self.network, x, batch.action, target, mask)
            else:
                q_new, loss = q_network.update(q, self.network, x, batch.action, target)
            if self.adaptive:
                err_target = model_error.targets(
                    lambda o, a: self.q_value(q.params, o, a), target, batch.cost,
                    batch.model_cost, x, batch.action, self.normalize(batch.next_obs, obs_stats),
                    batch.next_action, self.normalize(batch.model_next_obs, obs_stats),
                    hparams.discount)
                err, _ = model_error.update(err, self.error_network, x, batch.action, err_target)
            return (q_new, err), (loss, jnp.max(jnp.abs(target)))

        def run(carry):
            carry, (losses, targets) = jax.lax.scan(one_update, carry,
                                                    jax.random.split(key, cfg.updates_per_step))
            return carry, jnp.mean(losses), jnp.max(targets)

        zero = jnp.zeros((), jnp.float32)
        return jax.lax.cond(buffer.size >= cfg.batch_size, run, lambda c: (c, zero, zero), states)

    def _planned_values(self, key, q_params, states, means, hparams, lam, obs_stats=None):
        """V(s') by planning from each state of a batch (Alg. 1 line 10). Returns [B]."""
        _, biased_model = self.models(hparams)
        params = self.mppi_params(hparams, lam)
        q_fn = self.q_fn(q_params, obs_stats)

        def value(k, s, mean):
            _, _, info = mppi.plan(k, self.config.mppi, params, mppi.MPPIState(mean),
                                   biased_model, s, mppi.planner_dynamics(self.env), q_fn)
            return info.value

        keys = jax.random.split(key, jax.tree.leaves(states)[0].shape[0])
        return jax.lax.stop_gradient(jax.vmap(value)(keys, states, means))

    def evaluate(self, key: chex.PRNGKey, q_params: Any, lambda_: jax.Array, hparams: HParams,
                 starts: Any, obs_stats: Any = None) -> evaluation.EvalResult:
        """Validation episodes (reward [E], success [E], ess [E]) from the fixed starts, planning
        on the biased model with lambda (and the observation statistics) frozen. ``q_params``:
        ``planner_q(state)`` (Qhat's parameters; with the adaptive λ, also the error network's).
        (MPPI-true is
        this with ``hparams.bias = 0``: the biased model is then the true one.)"""
        true_model, biased_model = self.models(hparams)
        result = evaluation.run_episodes(
            key, self.env, self.config.mppi, self.mppi_params(hparams, lambda_), true_model,
            biased_model, starts, self.config.episode_length, self.q_fn(q_params, obs_stats))
        return result

    def train_steps(self, state: TrainState, hparams: HParams, length: int,
                    phase: Optional[int] = 0) -> tuple[TrainState, StepMetrics]:
        """``length`` training steps under ``lax.scan`` -> (state, StepMetrics [length]).

        ``phase``: how many steps into its episode ``state`` is (a Python int; ``init``'s state
        and every ``train_block``'s are at 0 when ``eval_every`` is a multiple of
        ``episode_length``). The next episode's start is then computed at episode ends only,
        from the scan's own (unbatched) index, so a ``vmap`` over seeds keeps it a branch.
        None: ``train_step``'s every-step reset (any state). Both are the same computation (to
        the bit where checked, compiled with XLA's default emitters).
        """
        n = self.config.episode_length
        if phase is None:
            return jax.lax.scan(lambda c, _: self.train_step(c, hparams), state, None,
                                length=length)
        return jax.lax.scan(
            lambda c, i: self.train_step(c, hparams, (phase + i + 1) % n == 0), state,
            jnp.arange(length))

    def train_block(self, state: TrainState, hparams: HParams, starts: Any,
                    do_train: Any = True) -> tuple[TrainState, BlockMetrics]:
        """``eval_every`` training steps under ``lax.scan``, then one validation.

        ``do_train`` may be a traced boolean: False skips the training steps (the validation at env
        step 0), so the step-0 validation and every later block are one compiled program.
        """

        def run(s):
            # every block starts an episode where eval_every is a multiple of its length
            aligned = self.config.eval_every % self.config.episode_length == 0
            s, metrics = self.train_steps(s, hparams, self.config.eval_every,
                                          0 if aligned else None)
            # train_max.cost is max |c| (the divergence bound's scale; a task's costs may be
            # negative, e.g. -reward of a Playground env)
            return s, (jax.tree.map(lambda m: jnp.mean(m, axis=0), metrics),
                       jax.tree.map(lambda m: jnp.max(m, axis=0),
                                    metrics._replace(cost=jnp.abs(metrics.cost))))

        def skip(s):
            zeros = StepMetrics(*(jnp.zeros((), jnp.float32) for _ in StepMetrics._fields))
            return s, (zeros, zeros)

        if isinstance(do_train, bool):
            state, (train_mean, train_max) = run(state) if do_train else skip(state)
        else:
            state, (train_mean, train_max) = jax.lax.cond(do_train, run, skip, state)
        # The validation key comes from the run's stream but does not advance it, so a run's
        # training trajectory does not depend on how often it is validated.
        lam = self.lambda_at(state.step, hparams)
        result = self.evaluate(jax.random.fold_in(state.key, 1), self.planner_q(state), lam,
                               hparams, starts, state.obs_stats)
        lam_states = jnp.full((4,), lam, jnp.float32)
        if self.adaptive:  # no λ_t: the block's mean one-step λ at the states it visited
            lam = jnp.where(state.step > 0, train_mean.lambda_, 1.0)
            at = result.lambda_.reshape(-1)
            lam_states = jnp.concatenate([jnp.mean(at)[None],
                                          jnp.quantile(at, jnp.array([0.1, 0.5, 0.9]))])
        return state, BlockMetrics(train_mean, train_max, result.reward, result.success, lam,
                                   result.ess, state.step, lam_states)

    def train(self, key: chex.PRNGKey, hparams: HParams, starts: Any) -> tuple[TrainState, BlockMetrics]:
        """The whole run as one program: validation at step 0, then ``num_blocks`` blocks.

        Returns the final state and ``BlockMetrics`` with a leading axis of num_blocks + 1.
        """
        state, first = self.train_block(self.init(key, hparams), hparams, starts, do_train=False)
        state, rest = jax.lax.scan(lambda s, _: self.train_block(s, hparams, starts), state, None,
                                   length=self.config.num_blocks)
        return state, jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, rest)


def make_train(env: Any, config: TrainConfig) -> Trainer:
    """The pure functions of a run on ``env`` (purejaxrl style: ``make_train(config)``).

    ``env`` is any ``mpqjax.task.Task``; a missing member or an ``MPPIConfig.action_dim`` that
    is not the task's raises here (TypeError / ValueError), not inside a traced ``plan``."""
    task_interface.check(env, config.mppi.action_dim)
    return Trainer(env, config)
