"""mpqjax: MPQ(lambda), MPPI blended with a learned Q-function, in pure JAX over MJX models.

Modules (one concept each):
  blend       the blended Q-estimate ``blended_q`` (eqs. 8-10)
  mppi        the MPPI planner over any JAX dynamics
  q_network   the Q-network (flax) and its Adam update (optax)
  q_ensemble  E Q-heads as one vmapped module, bootstrap-trained: Q's uncertainty
  model_error the learned errors of Q and of the biased model, in value units
  adaptive_lambda  λ per horizon step from those errors, by inverse variance
  buffer      the FIFO replay buffer (a pytree)
  schedule    lambda schedules
  train       the learning loop (``make_train``)
  task        the task interface (a ``typing.Protocol``) and its check
  evaluate    the validation protocol
  sharding    the planner's particles split over devices (CPU cores made devices)
  checkpoint  orbax checkpoints of a run (import it explicitly)
  brax_env    a task as a Brax Env; ppo: the Brax PPO baseline (import explicitly: they load brax)
  validate    range checks for configs
  small_linalg  small dots, Cholesky and triangular solves of an MJX step as elementwise arithmetic
  mjx_patch   the fusion barrier for deep MJX kinematic trees on XLA CPU
  envs        the tasks (installed from the top-level ``envs/`` folder)
"""

import importlib as _importlib

__version__ = "0.1.0"
__all__ = ["adaptive_lambda", "blend", "blended_q", "buffer", "evaluate", "model_error", "mppi",
           "q_ensemble", "q_network", "schedule", "sharding", "task", "train"]


def __getattr__(name):
    # Submodules load on first use (PEP 562): ``import mpqjax.envs`` to check a task name, as the
    # scripts do before anything else, then loads no JAX. ``mpqjax.mppi`` and
    # ``from mpqjax import mppi, blended_q`` work as with eager imports.
    if name == "blended_q":
        return _importlib.import_module("mpqjax.blend").blended_q
    if name in __all__:
        return _importlib.import_module(f"mpqjax.{name}")
    raise AttributeError(f"module 'mpqjax' has no attribute {name!r}")
