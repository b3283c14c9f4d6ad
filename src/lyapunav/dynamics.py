"""The one definition of the physics: the vehicle, the reward, distances and termination.

Everything here is a pure function of a :class:`~lyapunav.scenario.Scenario` and arrays with any
leading shape. The functions use ``jax.numpy``: they accept numpy arrays, return JAX arrays, and
can be traced inside ``jax.jit``, ``jax.vmap`` and ``jax.lax.scan``. No other module writes these
equations (DESIGN.md).

State s = (x, y, theta) (Eq. 14); action a = U3 = theta_v, the steering direction in radians.

**Exact classification of starts.** The compiled rollouts compute in float32, in which a start
exactly at the collision distance of an obstacle point can read closer than it (0.49999982 m for
(8.1, 6.2) and the block corner (8.5, 6.5)). Whether a *start* is in collision or outside the
area is therefore decided on the host, in float64 from the values the caller gives (the grid's
decimal values), by :meth:`~lyapunav.scenario.Scenario.is_free` (the one rule, also for training
starts); ``start_reward`` is Eq. 13 there (SPEC.md, Lyapunov analysis: the classification is
exact, whatever the float precision of the rollout). A value within
:data:`~lyapunav.scenario.EXACT_TOLERANCE` of the collision distance or of the area's edge is
taken to lie exactly on it, which is feasible (the SPEC's inequalities are strict).
"""

from __future__ import annotations

from types import ModuleType

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from lyapunav.scenario import TARGET_DISTANCE_FLOOR, Scenario

#: The float32 nearest pi (just above it), the bound of the action space in float32: the angle
#: that stands for pi, the end of (-pi, pi] that the action is wrapped into (Eq. 8).
PI_FLOAT32 = np.float32(np.pi)


def _xy(array: ArrayLike) -> jax.Array:
    return jnp.asarray(array)[..., :2]


def target_distance(scenario: Scenario, xy: ArrayLike) -> jax.Array:
    """dist_target = ||(x_t, y_t) - (x, y)|| (Eq. 12; also RelPos of Eq. 6). xy: (..., 2)."""
    xy = _xy(xy)
    target_x, target_y, _ = scenario.target
    return jnp.sqrt((xy[..., 0] - target_x) ** 2 + (xy[..., 1] - target_y) ** 2)


def obstacle_distance(scenario: Scenario, xy: ArrayLike) -> jax.Array:
    """dist_obs = min_j ||obs_j - (x, y)|| (Eq. 11). xy: (..., 2). +inf without obstacles."""
    xy = _xy(xy)
    if len(scenario.obstacles) == 0:
        return jnp.full(xy.shape[:-1], jnp.inf, dtype=jnp.result_type(xy, jnp.float32))
    points = jnp.asarray(scenario.obstacles, dtype=jnp.float32)
    # x and y apart rather than a (..., N, 2) difference: XLA fuses this into one reduction.
    gap_x = xy[..., 0, None] - points[:, 0]
    gap_y = xy[..., 1, None] - points[:, 1]
    return jnp.sqrt(jnp.min(gap_x * gap_x + gap_y * gap_y, axis=-1))


def reward_terms(scenario: Scenario, xy: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """The two terms of Eq. 13 at positions (..., 2): lambda_1 / dist_target^2, lambda_2 dist_obs^2.

    dist_target is floored at ``TARGET_DISTANCE_FLOOR``. A scenario without obstacles has no
    obstacle term (it is 0 there, where Eq. 11 would be infinite).
    """
    if len(scenario.obstacles) == 0:
        return distance_reward_terms(scenario, target_distance(scenario, xy), None)
    return distance_reward_terms(
        scenario, target_distance(scenario, xy), obstacle_distance(scenario, xy)
    )


def distance_reward_terms(
    scenario: Scenario, dist_target: ArrayLike, dist_obs: ArrayLike | None
) -> tuple[jax.Array, jax.Array]:
    """The two terms of Eq. 13 from the distances of Eqs. 11-12 (``dist_obs`` is ignored, and may
    be None, on a map without obstacles). The reward increases with dist_obs and decreases with
    dist_target, so distance bounds give reward bounds (the horizon profile uses this)."""
    return _reward_terms(jnp, scenario, dist_target, dist_obs)


def _reward_terms(xp: ModuleType, scenario: Scenario, dist_target, dist_obs):
    """Eq. 13's terms with the array module ``xp``: jax.numpy in the rollouts, numpy (float64)
    for the exact values of starts (:func:`start_reward`)."""
    dist_target = xp.maximum(xp.asarray(dist_target), TARGET_DISTANCE_FLOOR)
    target_term = scenario.lambda_1 / dist_target**2
    if len(scenario.obstacles) == 0:
        return target_term, xp.zeros_like(target_term)
    return target_term, scenario.lambda_2 * xp.asarray(dist_obs) ** 2


def distance_reward(
    scenario: Scenario, dist_target: ArrayLike, dist_obs: ArrayLike | None
) -> jax.Array:
    """Eq. 13 from the distances dist_target (Eq. 12) and dist_obs (Eq. 11)."""
    target_term, obstacle_term = distance_reward_terms(scenario, dist_target, dist_obs)
    return target_term + obstacle_term


def reward(scenario: Scenario, xy: ArrayLike) -> jax.Array:
    """reward = lambda_1 (1 / dist_target)^2 + lambda_2 dist_obs^2 (Eq. 13) at (..., 2)."""
    target_term, obstacle_term = reward_terms(scenario, xy)
    return target_term + obstacle_term


def fd(scenario: Scenario, rel_pos: ArrayLike) -> jax.Array:
    """The heading blend factor fd = 1 / (1 + exp(-alpha_3 RelPos)) (Eq. 7)."""
    return 1.0 / (1.0 + jnp.exp(-scenario.alpha_3 * jnp.asarray(rel_pos)))


def wrapped_action(action: ArrayLike) -> jax.Array:
    """The steering direction U3 wrapped into (-pi, pi] (SPEC.md, Decision), in float32.

    An action inside (-pi, pi] is kept as it is, bit for bit; +pi, -pi and float32(pi), which is
    slightly above pi (so that a saturated actor's pi * tanh(.) reaches it), all become
    float32(pi): +pi and -pi are the same direction and give the same heading.
    """
    action = jnp.asarray(action, jnp.result_type(action, jnp.float32))
    inside = (action > -PI_FLOAT32) & (action < PI_FLOAT32)
    return jnp.where(inside, action, -wrap_angle(-action))


def steering_direction(action: ArrayLike) -> jax.Array:
    """atan2(Vy, Vx) of Eq. 8 for the action U3: U3 wrapped into (-pi, pi] (SPEC.md, Decisions:
    atan2 keeps the quadrant; the action enters Eq. 8 wrapped, so that +pi and -pi give the
    same heading). float32 atan2 would put the direction of float32(pi) at -pi (its sine is
    -8.7e-8): that angle is taken as pi, so the heading never flips sign at the branch cut."""
    wrapped = wrapped_action(action)
    direction = jnp.arctan2(jnp.sin(wrapped), jnp.cos(wrapped))
    return jnp.where(wrapped >= PI_FLOAT32, PI_FLOAT32, direction)


def step(scenario: Scenario, state: ArrayLike, action: ArrayLike) -> jax.Array:
    """One agent decision and one Euler step of the vehicle (Eqs. 4-10).

    state: (..., 3) = (x, y, theta); action: (...,) steering direction U3 in radians, wrapped
    into (-pi, pi] first (:func:`wrapped_action`).
    x' = x + V cos(U3) dt, y' = y + V sin(U3) dt (Eqs. 4-5);
    theta' = fd atan2(Vy, Vx) + (1 - fd) theta_target (Eqs. 8-10), with fd of Eq. 7 taken at
    RelPos measured before the move (Eq. 6). atan2 keeps the quadrant (SPEC.md, Decision), and
    the direction of U3 = pi is pi (:func:`steering_direction`).
    """
    state = jnp.asarray(state)
    action = wrapped_action(action)
    velocity_x = scenario.speed * jnp.cos(action) * scenario.dt
    velocity_y = scenario.speed * jnp.sin(action) * scenario.dt
    blend = fd(scenario, target_distance(scenario, state))
    heading = blend * steering_direction(action) + (1.0 - blend) * scenario.target[2]
    return jnp.stack(
        [state[..., 0] + velocity_x, state[..., 1] + velocity_y, heading], axis=-1
    ).astype(jnp.result_type(state, jnp.float32))


def wrap_angle(angle: ArrayLike) -> jax.Array:
    """The same angle in [-pi, pi)."""
    return jnp.mod(jnp.asarray(angle) + jnp.pi, 2 * jnp.pi) - jnp.pi


def observe(scenario: Scenario, state: ArrayLike) -> jax.Array:
    """The observation (x, y, theta, RelPos), (..., 4) (SPEC.md, Observation)."""
    state = jnp.asarray(state)
    rel_pos = target_distance(scenario, state)
    return jnp.concatenate([state[..., :3], rel_pos[..., None]], axis=-1)


def collided(scenario: Scenario, xy: ArrayLike) -> jax.Array:
    """dist_obs < collision distance (Sec. 2.2). xy: (..., 2)."""
    return obstacle_distance(scenario, xy) < scenario.collision_distance


def outside(scenario: Scenario, xy: ArrayLike) -> jax.Array:
    """Outside the navigation area (leaving it ends the episode, Sec. 2.2). xy: (..., 2)."""
    xy = _xy(xy)
    x_min, x_max, y_min, y_max = scenario.area
    x, y = xy[..., 0], xy[..., 1]
    return (x < x_min) | (x > x_max) | (y < y_min) | (y > y_max)


def reached_goal(scenario: Scenario, xy: ArrayLike) -> jax.Array:
    """Within the goal radius of the target (outcome classification, SPEC.md)."""
    return target_distance(scenario, xy) <= scenario.goal_radius


# -- the exact classification of starts, on the host in float64 (module docstring) -----------


def start_infeasible(scenario: Scenario, xy: ArrayLike) -> np.ndarray:
    """Starts (..., 2) in collision or outside the area, exactly (SPEC.md: "infeasible";
    :meth:`~lyapunav.scenario.Scenario.is_free`)."""
    return ~scenario.is_free(np.asarray(xy, np.float64)[..., :2])


def start_reward(scenario: Scenario, xy: ArrayLike) -> np.ndarray:
    """Eq. 13 at positions (..., 2) in float64, from the exact distances: L = MaxReward -
    reward(s_0) and the target peak (L <= 0) are decided on it (SPEC.md)."""
    xy = np.asarray(xy, np.float64)[..., :2]
    target_x, target_y, _ = scenario.target
    dist_target = np.hypot(xy[..., 0] - target_x, xy[..., 1] - target_y)
    target_term, obstacle_term = _reward_terms(
        np, scenario, dist_target, scenario.start_obstacle_distance(xy)
    )
    return np.asarray(target_term + obstacle_term, np.float64)
