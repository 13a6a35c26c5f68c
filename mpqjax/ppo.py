"""Brax PPO as the model-free baseline, validated exactly like MPQ(lambda).

PPO trains on the *true* world through ``mpqjax.brax_env.BraxEnv`` with
``brax.training.agents.ppo.train``. After every ``eval_every`` env steps its deterministic policy is
scored by ``mpqjax.evaluate.run_controller`` on the same fixed start states, episode length and
reward as every other method. The paper reports PPO's "asymptotic performance", the mean of its
last 10 validations, as a dashed line.

Settings (paper appendix, where it speaks): policy network 2 x 64, value network 2 x 128; each PPO
iteration collects as many samples as MPQ(lambda) collects between two validations (cartpole:
4000 = 200 envs x 20-step unrolls; Brax needs ``batch_size * num_minibatches * unroll_length`` per
iteration). The discount is the task's gamma (0.99) rather than Brax's default 0.9. Our episodes
end only by a time limit; Brax's ``EpisodeWrapper`` marks that as truncation, which its GAE
does not treat as termination. Observation normalisation, reward scale, learning rate, entropy
cost and updates per batch come from a small sweep (see ``PPOConfig``); everything else is Brax's
default.

Presets (``PRESETS``, ``run.py --ppo-preset``): ``mpqjax`` is the above; ``playground`` is MuJoCo
Playground 0.2's tuned Brax PPO for its dm_control ``CartpoleSwingup``
(``mujoco_playground.config.dm_control_suite_params.brax_ppo_config``: 2048 envs, batch 1024 x 32
minibatches x 30-step unrolls = 983,040 samples per iteration, 16 updates per batch, discount
0.995, learning rate 1e-3, reward scale 10, Brax's default 4 x 32 policy and 5 x 256 value
networks, 60M steps); tests/test_playground.py checks it against the installed package.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable, NamedTuple, Optional

import jax
import numpy as np

from mpqjax import brax_env
from mpqjax import evaluate as evaluation
from mpqjax.validate import check_positive_ints


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Brax PPO settings we set; anything not listed is Brax's default."""

    policy_hidden: tuple[int, ...] = (64, 64)
    value_hidden: tuple[int, ...] = (128, 128)
    num_envs: int = 200
    unroll_length: int = 20
    batch_size: int = 50
    num_minibatches: int = 4
    discount: float = 0.99
    # Chosen by a small sweep on cartpole (seed 0, 10M env steps, mean validation reward of the
    # last 10 validations): Brax's defaults with normalised observations -693; lr 1e-3 and
    # reward scale 0.1 -336; these -262. Costs reach ~1e4 per step when the cart runs off, so
    # unscaled rewards and unnormalised observations make PPO's value loss explode.
    normalize_observations: bool = True
    reward_scaling: float = 0.1
    learning_rate: float = 3e-4
    entropy_cost: float = 1e-2
    num_updates_per_batch: int = 4
    # One device keeps the batch split (and so the results) independent of how many devices the
    # machine shows (the experiments make every CPU core a device); None is Brax's "all".
    max_devices_per_host: Optional[int] = 1

    def __post_init__(self):
        check_positive_ints("PPOConfig", self, ("num_envs", "unroll_length", "batch_size",
                                                "num_minibatches", "num_updates_per_batch"))
        if (self.batch_size * self.num_minibatches) % self.num_envs:
            raise ValueError("PPOConfig: batch_size * num_minibatches must be a multiple of "
                             f"num_envs ({self.batch_size} * {self.num_minibatches} vs {self.num_envs})")

    @property
    def samples_per_iteration(self) -> int:
        """Env steps collected per PPO iteration (one gradient phase)."""
        return self.batch_size * self.num_minibatches * self.unroll_length

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["samples_per_iteration"] = self.samples_per_iteration
        d["other_settings"] = "Brax 0.14.2 defaults"
        return d


PRESETS = {
    "mpqjax": PPOConfig(),
    "playground": PPOConfig(
        policy_hidden=(32,) * 4, value_hidden=(256,) * 5,  # Brax's make_ppo_networks defaults
        num_envs=2048, unroll_length=30, batch_size=1024, num_minibatches=32, discount=0.995,
        normalize_observations=True, reward_scaling=10.0, learning_rate=1e-3,
        entropy_cost=1e-2, num_updates_per_batch=16),
}


# A preset's own budget (env steps, validation interval): the playground tasks' default, and the
# default wherever a run picks a preset other than its task's. Ours as for our tasks; Playground's
# 60M steps rounded to whole iterations (62, as Brax rounds), validated every 2 iterations.
_PG_ITERATION = PRESETS["playground"].samples_per_iteration  # 983,040
PRESET_BUDGETS = {"mpqjax": (20_000_000, 40_000),
                  "playground": (62 * _PG_ITERATION, 2 * _PG_ITERATION)}


def preset(name: str) -> PPOConfig:
    """The PPO settings named ``name`` (a key of ``PRESETS``)."""
    if name not in PRESETS:
        raise ValueError(f"unknown PPO preset {name!r}; known: {', '.join(PRESETS)}")
    return PRESETS[name]


class PPOResult(NamedTuple):
    """steps: [V] env steps at each validation; reward: [V, E] validation episode rewards;
    success: [V, E] bool, episode successes (all False for a task without a success criterion);
    train_s: training wall time excluding validations and the first (compiling) epoch;
    steps_per_s: env steps per second over that time; compile_s: the first epoch's wall time."""

    steps: np.ndarray
    reward: np.ndarray
    success: np.ndarray
    train_s: float
    steps_per_s: float
    compile_s: float
    params: Any


def asymptotic(rewards_per_validation: np.ndarray, last: int = 10) -> float:
    """The paper's PPO summary: mean validation reward of the last ``last`` validations."""
    return float(np.mean(np.asarray(rewards_per_validation)[-last:]))


def train(env: Any, config: PPOConfig, seed: int, num_timesteps: int, eval_every: int,
          starts: Any, episode_length: int,
          on_validation: Optional[Callable[[int, float], None]] = None,
          validators: Optional[dict] = None) -> PPOResult:
    """Trains PPO on the true world of ``env`` and validates it every ``eval_every`` env steps.

    Args:
      env: the task.
      config: PPO settings.
      seed: training seed.
      num_timesteps: env steps to train for (a multiple of eval_every).
      eval_every: env steps between validations (a multiple of samples_per_iteration).
      starts: the fixed validation starts (leaves [E, ...]).
      episode_length: steps per training and validation episode.
      on_validation: called with (env_step, mean validation reward) after each validation.
      validators: a dict shared by the calls of one run (the seeds of a method): the jitted
        validation is kept there under its settings, so later seeds reuse it instead of
        tracing it again (Brax builds the same policy network for every seed of a config).
    """
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo_train

    if eval_every % config.samples_per_iteration:
        raise ValueError(f"eval_every ({eval_every}) must be a multiple of PPO's samples per "
                         f"iteration ({config.samples_per_iteration})")
    if num_timesteps % eval_every or num_timesteps < eval_every:
        raise ValueError(f"num_timesteps ({num_timesteps}) must be a positive multiple of "
                         f"eval_every ({eval_every})")
    true_model = env.nominal_model()
    network_factory = lambda *a, **kw: ppo_networks.make_ppo_networks(
        *a, policy_hidden_layer_sizes=config.policy_hidden,
        value_hidden_layer_sizes=config.value_hidden, **kw)

    validators = {} if validators is None else validators
    validate_key = (id(env), config, episode_length, id(starts))
    last = {}
    steps, rewards, successes, epoch_times, val_times = [], [], [], [], []
    clock = {"t": time.perf_counter()}
    key = jax.random.fold_in(jax.random.PRNGKey(seed), 11)

    def policy_params_fn(step, make_policy, params):
        epoch_times.append(time.perf_counter() - clock["t"])
        t0 = time.perf_counter()
        if validate_key not in validators:
            def run(k, p):
                policy = make_policy(p, deterministic=True)

                def controller(k_t, c_state, s):
                    action, _ = policy(env.observe(true_model, s), k_t)
                    return brax_env.to_env_action(env, action), c_state

                return evaluation.run_controller(k, env, true_model, starts, episode_length,
                                                 controller, ())
            validators[validate_key] = jax.jit(run)
        result = validators[validate_key](jax.random.fold_in(key, step), params)
        r = np.asarray(result.reward)
        steps.append(int(step))
        rewards.append(r)
        successes.append(np.asarray(result.success))
        last["params"] = params
        if on_validation is not None:
            on_validation(int(step), float(r.mean()))
        val_times.append(time.perf_counter() - t0)
        clock["t"] = time.perf_counter()

    ppo_train.train(
        environment=brax_env.BraxEnv(env, true_model),
        num_timesteps=num_timesteps,
        num_evals=num_timesteps // eval_every + 1,
        run_evals=False,
        episode_length=episode_length,
        num_envs=config.num_envs,
        unroll_length=config.unroll_length,
        batch_size=config.batch_size,
        num_minibatches=config.num_minibatches,
        discounting=config.discount,
        normalize_observations=config.normalize_observations,
        reward_scaling=config.reward_scaling,
        learning_rate=config.learning_rate,
        entropy_cost=config.entropy_cost,
        num_updates_per_batch=config.num_updates_per_batch,
        network_factory=network_factory,
        seed=seed,
        max_devices_per_host=config.max_devices_per_host,
        policy_params_fn=policy_params_fn,
    )
    # epoch_times[0] is the set-up before the first validation; [1] includes compiling the epoch.
    compile_s = float(sum(epoch_times[:2]))
    steady = epoch_times[2:]
    train_s = float(sum(steady))
    steps_per_s = (len(steady) * eval_every / train_s) if steady else float("nan")
    return PPOResult(np.asarray(steps), np.stack(rewards), np.stack(successes), train_s, steps_per_s, compile_s,
                     last["params"])
