"""Gradient optimisers from optax (docs/model.md section 6): adam, or L-BFGS with optax's zoom line search,
minimising F = |r|^2 / 2 [-] from one start, as an init / step pair on the fit state
(identify.fit_state).

The gradient is reverse mode (jax.value_and_grad), the cheap direction when there are many
parameters, through rollouts in jax.checkpoint segments of CHECKPOINT_STEPS steps (memory
~N/K + K steps instead of N). A start stops on
    "gradient": |grad F|_inf <= gtol * max(F, 1);
    "cost": the relative change of F over the last 10 iterations <= ftol;
    "max_iterations" (given by the driver, identify.optimize.run).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from tdyn.identify.fit_state import FitState, Optimizer, next_iteration
from tdyn.identify.residuals import Problem, _evaluate

CHECKPOINT_STEPS = 50  # reverse mode: rollout segments under jax.checkpoint
WINDOW = 10  # iterations over which the "cost" test compares F


def optax_optimizer(problem: Problem, options) -> Optimizer:
    """options.optimizer "adam" (learning rate options.learning_rate, in the unconstrained space) or
    "lbfgs", with the tolerances ftol and gtol of `options` (identify.optimize.Options)."""
    import optax

    opt = optax.adam(options.learning_rate) if options.optimizer == "adam" else optax.lbfgs()
    static = dataclasses.replace(problem.static, checkpoint_steps=CHECKPOINT_STEPS)

    def cost(x, arrays):
        r, _ = _evaluate(static, problem.expand(x), arrays, with_jacobian=False)
        return 0.5 * jnp.sum(r * r)

    @jax.jit
    def update(x, opt_state, arrays):
        v, g = jax.value_and_grad(cost)(x, arrays)
        if options.optimizer == "adam":
            updates, opt_state = opt.update(g, opt_state, x)
        else:
            updates, opt_state = opt.update(g, opt_state, x, value=v, grad=g, value_fn=lambda z: cost(z, arrays))
        return optax.apply_updates(x, updates), opt_state, v, g

    def init(state: FitState) -> FitState:
        """The optimiser's state (fresh, or the checkpoint's leaves cast to the fresh state's dtypes)
        and, for a fresh start, the first cost in the history."""
        x = jnp.asarray(state.x[0])
        template = opt.init(x)
        leaves, treedef = jax.tree.flatten(template)
        opt_state = template if state.opt_state is None else jax.tree.unflatten(
            treedef, [jnp.asarray(np.array(v, dtype=np.asarray(t).dtype)) for v, t in zip(state.opt_state, leaves)])
        history = state.history if len(state.history) else np.array([[float(cost(x, problem.arrays))]])
        return dataclasses.replace(state, opt_state=opt_state, history=history)

    def step(state: FitState) -> FitState:
        x, opt_state, v, g = update(jnp.asarray(state.x[0]), state.opt_state, problem.arrays)
        new_cost = np.array([float(cost(x, problem.arrays))])
        history = np.concatenate([state.history, new_cost[None, :]])
        reason = ""
        if float(jnp.max(jnp.abs(g))) <= options.gtol * max(float(v), 1.0):
            reason = "gradient"
        elif len(history) > WINDOW and abs(history[-WINDOW - 1][0] - new_cost[0]) <= options.ftol * new_cost[0]:
            reason = "cost"
        return next_iteration(state, x=np.asarray(x)[None, :].copy(), cost=new_cost, done=np.array([bool(reason)]),
                              reason=(reason,), opt_state=opt_state)

    return Optimizer(init, step)
