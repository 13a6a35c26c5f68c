"""mpqjax: MPQ(lambda), MPPI blended with a learned Q-function, in pure JAX over MJX models.

Modules (one concept each):
  blend       the blended Q-estimate ``blended_q`` (eqs. 8-10)
  mppi        the MPPI planner over any JAX dynamics
  q_network   the Q-network (flax) and its Adam update (optax)
  buffer      the FIFO replay buffer (a pytree)
  schedule    lambda schedules
  train       the learning loop (``make_train``)
  evaluate    the validation protocol
  envs        the tasks (installed from the top-level ``envs/`` folder)
"""

from mpqjax import blend, buffer, evaluate, mppi, q_network, schedule, train
from mpqjax.blend import blended_q

__version__ = "0.1.0"
__all__ = ["blend", "blended_q", "buffer", "evaluate", "mppi", "q_network", "schedule", "train"]
