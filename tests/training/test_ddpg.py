"""DDPG with MATLAB's semantics (SPEC.md, Tables 3-4): each rule on its own, then the loop."""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from lyapunav.rollout import NONE
from lyapunav.training.ddpg import DDPG
from lyapunav.training.noise import OUNoise, ou_noise_step
from lyapunav.training.optimizers import (
    clip_by_tensor_norm,
    optimizer,
    regularize_and_clip,
    soft_update,
)
from lyapunav.training.presets import NetworkTrainingSpec, NoiseSpec, Preset
from lyapunav.training.record import MemberSettings, member_settings_of, moving_average
from lyapunav.training.replay import (
    ACTION,
    NEXT_OBSERVATION,
    OBSERVATION,
    REWARD,
    TERMINAL,
    buffer_add,
    buffer_sample,
    empty_buffer,
)

#: A small configuration that every loop test shares, so that it compiles once: two agents,
#: chunks of CHUNK steps; the stop value is out of reach unless a test lowers it.
SMALL = {
    "agent.experience_buffer_length": 2000,
    "agent.mini_batch_size": 16,
    "training.max_steps_per_episode": 60,
    "training.score_averaging_window_length": 3,
    "training.stop_training_criteria": "AverageReward",
    "training.stop_training_value": 1e30,
}
CHUNK = 100


def small_preset(**extra) -> Preset:
    return Preset.shipped("tuned").with_overrides({**SMALL, **extra})


@pytest.fixture(scope="module")
def trainer() -> DDPG:
    from lyapunav import Scenario

    return DDPG(small_preset(), Scenario.paper())


def advance(trainer: DDPG, state, chunks: int = 1):
    """Run ``chunks`` chunks of CHUNK steps; the logs concatenated along the step axis.

    ``run`` donates its input, so it gets a copy: the caller's state stays valid.
    """
    state, logs = jax.tree_util.tree_map(jnp.copy, state), []
    for _ in range(chunks):
        state, log = trainer.run(state, CHUNK)
        logs.append(log)
    return state, jax.tree_util.tree_map(lambda *parts: np.concatenate(parts), *logs)


def agent(tree, index: int):
    return jax.tree_util.tree_map(lambda leaf: leaf[index], tree)


def leaves_equal(a, b) -> bool:
    return all(jax.tree_util.tree_leaves(jax.tree_util.tree_map(np.array_equal, a, b)))


# -- Ornstein-Uhlenbeck noise (Table 3) ------------------------------------------------------


def test_ou_noise_mean_attraction_uses_the_sample_time():
    spec = NoiseSpec(mean=0.0, mean_attraction_constant=0.15, variance=0.0)
    noise = ou_noise_step(OUNoise(jnp.float32(2.0), jnp.float32(0.0)), jax.random.key(0), spec, 0.1)
    np.testing.assert_allclose(noise.value, 2.0 + 0.15 * (0.0 - 2.0) * 0.1, rtol=1e-6)


def test_ou_noise_variance_is_a_standard_deviation():
    spec = NoiseSpec(variance=0.1)
    keys = jax.random.split(jax.random.key(1), 20000)
    start = OUNoise(jnp.zeros(()), jnp.float32(0.1))
    values = jax.vmap(lambda key: ou_noise_step(start, key, spec, 0.1).value)(keys)
    assert float(jnp.std(values)) == pytest.approx(0.1 * math.sqrt(0.1), rel=0.03)
    assert abs(float(jnp.mean(values))) < 0.002


def test_ou_sigma_decays_after_every_step_down_to_its_floor():
    spec = NoiseSpec(variance=0.1, variance_decay_rate=1e-5, variance_min=0.0)
    noise = ou_noise_step(OUNoise(jnp.zeros(()), jnp.float32(0.1)), jax.random.key(0), spec, 0.1)
    assert float(noise.sigma) == pytest.approx(0.1 * (1 - 1e-5), rel=1e-7)
    floored = NoiseSpec(variance=0.1, variance_decay_rate=0.5, variance_min=0.04)
    noise = OUNoise(jnp.zeros(()), jnp.float32(0.1))
    for _ in range(5):
        noise = ou_noise_step(noise, jax.random.key(0), floored, 0.1)
    assert float(noise.sigma) == pytest.approx(0.04)


def test_trainer_decays_sigma_once_per_agent_step(trainer):
    state, _ = advance(trainer, trainer.init_population([0, 1]))
    noise = trainer.preset.agent.noise
    expected = noise.variance * (1 - noise.variance_decay_rate) ** CHUNK
    assert float(state.noise.sigma[0]) == pytest.approx(expected, rel=1e-5)


# -- gradient threshold, L2, Adam (Tables 1-2) -----------------------------------------------


def test_gradient_threshold_clips_each_tensor_on_its_own():
    gradients = {"big": jnp.full((4,), 3.0), "small": jnp.array([0.3, 0.4])}
    clipped, _ = clip_by_tensor_norm(1.0).update(gradients, optax.EmptyState())
    assert float(jnp.linalg.norm(clipped["big"])) == pytest.approx(1.0)
    np.testing.assert_allclose(clipped["big"], jnp.full((4,), 0.5))
    np.testing.assert_array_equal(clipped["small"], gradients["small"])  # norm 0.5 <= 1


def test_l2_is_coupled_on_weights_only_and_comes_before_clipping():
    spec = NetworkTrainingSpec(
        learn_rate=1.0, gradient_threshold=100.0, l2_regularization_factor=0.01
    )
    params = {"fc1": {"kernel": jnp.full((2, 2), 3.0), "bias": jnp.full((2,), 5.0)}}
    gradients = {"fc1": {"kernel": jnp.ones((2, 2)), "bias": jnp.ones((2,))}}
    transform = regularize_and_clip(spec)
    out, _ = transform.update(gradients, transform.init(params), params)
    np.testing.assert_allclose(out["fc1"]["kernel"], 1.0 + 0.01 * 3.0)
    np.testing.assert_allclose(out["fc1"]["bias"], 1.0)
    tight = NetworkTrainingSpec(
        learn_rate=1.0, gradient_threshold=1.0, l2_regularization_factor=1.0
    )
    big = {"fc1": {"kernel": jnp.full((2, 2), 300.0), "bias": jnp.zeros((2,))}}
    zero = jax.tree_util.tree_map(jnp.zeros_like, big)
    transform = regularize_and_clip(tight)
    out, _ = transform.update(zero, transform.init(big), big)
    assert float(jnp.linalg.norm(out["fc1"]["kernel"])) == pytest.approx(1.0)  # L2 then clip


def test_optimizer_is_adam_with_the_learn_rate():
    spec = NetworkTrainingSpec(learn_rate=1e-3, gradient_threshold=1e9, l2_regularization_factor=0)
    params = {"fc1": {"kernel": jnp.ones((3, 2)), "bias": jnp.zeros((2,))}}
    ours, reference = optimizer(spec), optax.adam(1e-3, b1=0.9, b2=0.999, eps=1e-8)
    ours_state, reference_state = ours.init(params), reference.init(params)
    for seed in range(3):
        gradient = jax.tree_util.tree_map(
            lambda leaf, s=seed: jax.random.normal(jax.random.key(s), leaf.shape), params
        )
        step, ours_state = ours.update(gradient, ours_state, params)
        expected, reference_state = reference.update(gradient, reference_state, params)
        for a, b in zip(
            jax.tree_util.tree_leaves(step), jax.tree_util.tree_leaves(expected), strict=True
        ):
            np.testing.assert_allclose(a, b, rtol=1e-6)


# -- soft target update, replay buffer, moving average ---------------------------------------


def test_soft_update_formula():
    target, online = {"w": jnp.zeros(3)}, {"w": jnp.ones(3)}
    np.testing.assert_allclose(soft_update(target, online, 1e-3)["w"], 1e-3)


def test_update_soft_updates_targets_after_the_gradient_step(trainer):
    learner = agent(trainer.init_population([0, 1]).learner, 0)
    batch = jax.random.uniform(jax.random.key(0), (16, 11), minval=0.5, maxval=10.0)
    batch = batch.at[:, TERMINAL].set(0.0)
    new, losses = jax.jit(trainer.update)(learner, batch)  # one program, not ~200 eager ones
    tau = trainer.preset.agent.target_smooth_factor
    for target, old, online in (
        (new.target_actor, learner.target_actor, new.actor),
        (new.target_critic, learner.target_critic, new.critic),
    ):
        expected = jax.tree_util.tree_map(lambda t, o: tau * o + (1 - tau) * t, old, online)
        for a, b in zip(
            jax.tree_util.tree_leaves(target), jax.tree_util.tree_leaves(expected), strict=True
        ):
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9)
    assert not leaves_equal(new.actor, learner.actor)
    assert np.all(np.isfinite(np.asarray(losses)))


def test_ring_buffer_overwrites_the_oldest_rows():
    buffer = empty_buffer(5)
    for value in range(7):
        buffer = buffer_add(buffer, jnp.full((11,), float(value)), jnp.asarray(True))
    np.testing.assert_array_equal(buffer.data[:, 0], [5, 6, 2, 3, 4])
    assert int(buffer.position) == 2 and int(buffer.size) == 5
    unchanged = buffer_add(buffer, jnp.full((11,), 9.0), jnp.asarray(False))
    assert leaves_equal(unchanged, buffer)


def test_mini_batches_come_from_the_filled_rows_only():
    buffer = empty_buffer(100)
    for value in range(3):
        buffer = buffer_add(buffer, jnp.full((11,), value + 1.0), jnp.asarray(True))
    batch = buffer_sample(buffer, jax.random.key(0), 128)
    assert set(np.unique(batch[:, 0]).tolist()) == {1.0, 2.0, 3.0}


def test_moving_average_over_the_available_episodes():
    window = jnp.zeros(4).at[0].set(10.0).at[1].set(20.0)
    assert float(moving_average(window, jnp.asarray(2))) == pytest.approx(15.0)
    full = jnp.array([1.0, 2.0, 3.0, 4.0])
    assert float(moving_average(full, jnp.asarray(9))) == pytest.approx(2.5)


# -- the loop ---------------------------------------------------------------------------------


def test_one_gradient_step_per_env_step_once_a_batch_is_stored(trainer):
    state, log = advance(trainer, trainer.init_population([0, 1]))
    batch = trainer.preset.agent.mini_batch_size
    np.testing.assert_array_equal(state.record.gradient_steps, [CHUNK - (batch - 1)] * 2)
    np.testing.assert_array_equal(log.learned[:, 0], np.arange(1, CHUNK + 1) >= batch)
    np.testing.assert_array_equal(state.buffer.size, [CHUNK, CHUNK])


@pytest.fixture(scope="module")
def trained(trainer):
    """Two agents after 6 chunks (several episodes each) and their logs."""
    return advance(trainer, trainer.init_population([0, 1]), 6)


def test_episodes_end_at_the_step_limit_and_truncation_is_not_terminal(trained):
    state, log = trained
    done = np.asarray(log.episode_done)
    lengths, outcomes = np.asarray(log.episode_steps)[done], np.asarray(log.outcome)[done]
    assert lengths.max() <= 60
    assert np.all((outcomes == NONE) == (lengths == 60))
    data = np.asarray(state.buffer.data[0])
    truncated = np.flatnonzero(done[:, 0] & (np.asarray(log.outcome[:, 0]) == NONE))
    ended = np.flatnonzero(done[:, 0] & (np.asarray(log.outcome[:, 0]) != NONE))
    assert len(truncated) and len(ended)
    assert np.all(data[truncated, TERMINAL] == 0.0) and np.all(data[ended, TERMINAL] == 1.0)
    np.testing.assert_array_equal(state.record.episodes, done.sum(axis=0))


def test_episodes_start_from_the_scenarios_start_distribution(trainer, trained):
    state, log = trained
    data = np.asarray(state.buffer.data[0])
    starts = np.flatnonzero(np.asarray(log.episode_done[:-1, 0])) + 1
    xy = data[np.concatenate([[0], starts]), OBSERVATION][:, :2]
    np.testing.assert_array_equal(xy, np.round(xy))
    free = {tuple(cell) for cell in trainer.scenario.free_start_cells().tolist()}
    assert {tuple(point) for point in xy.tolist()} <= free


def test_starts_over_the_area_cover_the_positions_the_analysis_judges(trainer):
    area = DDPG(small_preset(**{"training.starts": "area"}), trainer.scenario)
    keys = jax.random.split(jax.random.key(0), 4000)
    starts = np.asarray(jax.vmap(lambda key: area.training_start((), key))(keys))
    x_low, x_high, y_low, y_high = trainer.scenario.area
    assert starts[:, 0].min() >= x_low and starts[:, 0].max() <= x_high
    assert starts[:, 1].min() >= y_low and starts[:, 1].max() <= y_high
    assert np.mean(starts[:, 0] > 10) > 0.15 and np.mean(starts[:, 1] > 10) > 0.15  # beyond 0..10
    assert np.mean(starts[:, :2] != np.round(starts[:, :2])) > 0.99  # not the integer cells
    assert trainer.scenario.is_free(starts[:, :2].astype(np.float64)).all()
    assert 0 <= starts[:, 2].min() < 0.1 and 2 * math.pi - 0.1 < starts[:, 2].max() < 2 * math.pi
    # the agent keeps its scenario: only the start distribution of training changes
    assert area.scenario == trainer.scenario and area.start_scenario != trainer.scenario


def test_a_share_of_the_starts_over_the_area_the_rest_from_the_scenario(trainer):
    mixed = DDPG(
        small_preset(**{"training.starts": "area", "training.area_share": 0.3}), trainer.scenario
    )
    keys = jax.random.split(jax.random.key(1), 4000)
    starts = np.asarray(jax.vmap(lambda key: mixed.training_start((), key))(keys))
    free = {tuple(cell) for cell in trainer.scenario.free_start_cells().tolist()}
    on_cells = np.array([tuple(point) in free for point in starts[:, :2].tolist()])
    # the integer cells of the scenario's distribution, else continuous over the area
    assert np.mean(~on_cells) == pytest.approx(0.3, abs=0.03)
    assert np.mean(starts[~on_cells, 0] > 10) > 0.15
    assert trainer.scenario.is_free(starts[:, :2].astype(np.float64)).all()


def test_an_area_share_needs_starts_over_the_area():
    from lyapunav.errors import PresetError

    with pytest.raises(PresetError, match="area_share"):
        small_preset(**{"training.area_share": 0.5})


def test_actions_are_clipped_to_the_action_bounds(trained):
    state, _ = trained
    assert np.all(np.abs(np.asarray(state.buffer.data[:, :600, ACTION])) <= math.pi)


def test_same_seed_same_result_and_seeds_differ(trainer, trained):
    again, _ = advance(trainer, trainer.init_population([0, 1]), 6)
    assert leaves_equal(again, trained[0])
    kernels = np.asarray(again.learner.actor["ActorFC1"]["kernel"])
    assert not np.array_equal(kernels[0], kernels[1])


def test_an_agent_in_a_population_trains_as_it_would_alone(trainer):
    together, _ = advance(trainer, trainer.init_population([7, 8]))
    alone, _ = advance(trainer, trainer.init_population([9, 8]))
    for a, b in zip(
        jax.tree_util.tree_leaves(together.learner.actor),
        jax.tree_util.tree_leaves(alone.learner.actor),
        strict=True,
    ):
        np.testing.assert_allclose(a[1], b[1], rtol=1e-4, atol=1e-6)
    assert int(together.record.episodes[1]) == int(alone.record.episodes[1])


def test_a_stopped_agent_stops_changing_while_the_others_continue(trainer, trained):
    state = trained[0]
    reason = jnp.array([1, 0], jnp.int32)
    stopped = state._replace(record=state.record._replace(stop_reason=reason))
    frozen = jax.tree_util.tree_map(lambda leaf: np.asarray(leaf).copy(), agent(stopped, 0))
    moving = jax.tree_util.tree_map(lambda leaf: np.asarray(leaf).copy(), agent(stopped, 1))
    after, log = advance(trainer, stopped)
    assert leaves_equal(agent(after, 0), frozen)
    assert not leaves_equal(agent(after, 1).learner, moving.learner)
    assert not np.asarray(log.active[:, 0]).any() and np.asarray(log.active[:, 1]).all()


def with_limits(state, **limits):
    return state._replace(
        limits=state.limits._replace(
            **{
                name: jnp.asarray(value, getattr(state.limits, name).dtype)
                for name, value in limits.items()
            }
        )
    )


def test_stop_on_the_average_return_over_the_available_episodes(trainer):
    # A stop value below any return: agent 0 stops at its first episode's end (MATLAB's running
    # average is over the episodes so far); agent 1 keeps training.
    state = with_limits(trainer.init_population([0, 1]), stop_value=[-1.0, 1e30])
    state, log = advance(trainer, state, 2)
    assert int(state.record.episodes[0]) == 1
    np.testing.assert_array_equal(state.record.stop_reason, [1, 0])
    assert int(state.record.total_steps[0]) == int(np.asarray(log.active[:, 0]).sum())


def test_episode_limit_and_step_limit(trainer):
    state = with_limits(
        trainer.init_population([0, 1]), max_episodes=[2, 10_000], max_total_steps=[0, 77]
    )
    state, _ = advance(trainer, state, 3)
    assert int(state.record.episodes[0]) == 2
    assert int(state.record.total_steps[1]) == 77
    np.testing.assert_array_equal(state.record.stop_reason, [2, 3])


def test_best_is_the_highest_moving_average_over_a_full_window(trained):
    state, log = trained
    done = np.asarray(log.episode_done[:, 0])
    averages = np.asarray(log.average_return[:, 0])[done]
    assert len(averages) > 3
    # The window (3 episodes) is full from the third episode on.
    assert float(state.record.best_average_return[0]) == pytest.approx(averages[2:].max())
    assert not leaves_equal(agent(state.best_actor, 0), agent(state.learner.actor, 0))


# -- the trust region on the actor (agent.anchor_weight) -----------------------------


def _anchor_case(trainer):
    """A learner, a mini-batch and an anchor actor that differs from the learner's."""
    learner = agent(trainer.init_population([0, 1]).learner, 0)
    anchor = agent(trainer.init_population([5, 6]).learner, 0).actor
    batch = jax.random.uniform(jax.random.key(3), (16, 11), minval=0.5, maxval=10.0)
    return learner, batch.at[:, TERMINAL].set(0.0), anchor


def test_anchor_weight_zero_leaves_the_update_unchanged(trainer):
    """The weight is data: an agent with weight 0 in a program with the trust region's term
    (the free agents of an improve round) learns as without the term. Within that program the
    anchor then counts for nothing, bit for bit: two different anchors give the same update.
    Against the program without the term it agrees to float32 rounding only: two programs may
    round differently (1-ulp differences in some weights on an AMD EPYC; bit-equal on the CPUs
    this ran on before)."""
    learner, batch, anchor = _anchor_case(trainer)
    other = agent(trainer.init_population([7, 8]).learner, 0).actor
    update = jax.jit(trainer.update)  # one program, not ~200 eager ones
    plain, plain_losses = update(learner, batch)
    with_anchor, losses = update(learner, batch, (anchor, jnp.float32(0.0)))
    with_other, other_losses = update(learner, batch, (other, jnp.float32(0.0)))
    assert not leaves_equal(anchor, other)
    assert leaves_equal(with_anchor, with_other)
    np.testing.assert_array_equal(np.asarray(losses), np.asarray(other_losses))
    close = functools.partial(np.testing.assert_allclose, rtol=1e-6, atol=1e-9)
    jax.tree_util.tree_map(close, with_anchor, plain)
    np.testing.assert_allclose(np.asarray(losses), np.asarray(plain_losses), rtol=1e-6)


def test_anchor_adds_its_penalty_to_the_actor_loss(trainer):
    weight = 7.0
    learner, batch, anchor = _anchor_case(trainer)
    update = jax.jit(trainer.update)
    critic, plain = update(learner, batch)
    new, losses = update(learner, batch, (anchor, jnp.float32(weight)))
    # The critic step does not depend on the anchor: the same critic, the same Q.
    assert leaves_equal(new.critic, critic.critic)
    apply = trainer.networks.actor_apply
    observation = batch[:, OBSERVATION]
    gap = apply(learner.actor, observation) - apply(anchor, observation)
    penalty = weight * float(jnp.mean(gap**2))
    assert penalty > 1e-3
    np.testing.assert_allclose(float(losses[2]), float(plain[2]), rtol=1e-6)  # mean Q
    np.testing.assert_allclose(float(losses[1]), float(plain[1]) + penalty, rtol=1e-5)


def test_anchor_pulls_the_actor_towards_the_anchor(trainer):
    """Gradient steps on the penalty alone (a strong weight) bring pi towards pi_a."""
    learner, batch, anchor = _anchor_case(trainer)
    apply = trainer.networks.actor_apply
    observation = batch[:, OBSERVATION]

    def gap(actor):
        return float(jnp.mean((apply(actor, observation) - apply(anchor, observation)) ** 2))

    before = gap(learner.actor)
    update = jax.jit(trainer.update)  # one program for the 50 steps, not 50 eager ones
    for _ in range(50):
        learner, _ = update(learner, batch, (anchor, jnp.float32(1e4)))
    assert gap(learner.actor) < 0.5 * before


def test_training_without_tracking_anchors_to_the_agent_it_started_from(trainer):
    """A continued run holds its start as the anchor (the best-stable slot) until tracked."""
    state = trainer.init_population([0, 1])
    start = agent(trainer.init_population([9, 9]).learner, 0)
    state = trainer.start_from(state, start.actor, start.critic)
    assert leaves_equal(agent(state.snapshots.best_actor, 1), start.actor)


def test_one_program_trains_anchored_and_free_agents(trainer):
    """The trust region's weight and where the noise starts are data: one program with the
    trust region's term trains, side by side, an agent with weight 0 and noise from its mean as
    the plain program does, and one within the trust region as if it trained alone."""
    scenario = trainer.scenario
    anchored_preset = small_preset(
        **{"agent.anchor_weight": 50.0, "agent.noise.episode_start": "stationary"}
    )
    shared = DDPG(small_preset(), scenario, trust_region=True)
    member = MemberSettings(jnp.array([0.0, 50.0]), jnp.array([False, True]))
    mixed, _ = advance(shared, shared.init_population([0, 1], member=member))
    plain, _ = advance(trainer, trainer.init_population([0, 1]))
    close = functools.partial(np.testing.assert_allclose, rtol=1e-5, atol=1e-6)
    jax.tree.map(close, agent(mixed, 0), agent(plain, 0))
    both = shared.init_population([0, 1], member=member_settings_of(anchored_preset.agent))
    anchored, _ = advance(shared, both)
    assert leaves_equal(agent(mixed, 1), agent(anchored, 1))
    assert not leaves_equal(agent(mixed.learner, 1).actor, agent(plain.learner, 1).actor)
    assert not leaves_equal(agent(mixed.noise, 1), agent(plain.noise, 1))
    # the runs of an improve round (each continues an agent) share one trainer
    from lyapunav.training.run import trainer_for
    from lyapunav.training.starts import scenario_start

    free_run = trainer_for(small_preset(), scenario, scenario_start, trust_region=True)
    assert trainer_for(anchored_preset, scenario, scenario_start, True) is free_run
    assert trainer_for(anchored_preset, scenario, scenario_start) is free_run
    assert trainer_for(small_preset(), scenario, scenario_start) is not free_run


# -- the direction encoding (inputs.action_encoding) -------------------------------------------


def test_direction_encoding_wraps_the_noisy_action_and_the_anchor_gap(trainer):
    """With the direction encoding the noise turns the direction (wrapped into [-pi, pi)), where
    the paper's angle clips at +-pi; the trust region measures the angle between directions."""
    direction = DDPG(
        small_preset(**{"inputs.action_encoding": "direction", "agent.anchor_weight": 1.0}),
        trainer.scenario,
    )
    greedy, noise = jnp.array([3.0, -3.0, 0.5]), jnp.array([0.5, -0.5, 0.25])
    np.testing.assert_allclose(
        direction.noisy_action(greedy, noise), [3.5 - 2 * math.pi, 2 * math.pi - 3.5, 0.75], 1e-6
    )
    np.testing.assert_allclose(trainer.noisy_action(greedy, noise), [math.pi, -math.pi, 0.75])
    gap = direction.action_difference(jnp.array([3.1, 0.2]), jnp.array([-3.1, 0.5]))
    np.testing.assert_allclose(gap, [6.2 - 2 * math.pi, -0.3], atol=1e-6)
    np.testing.assert_allclose(trainer.action_difference(jnp.array([3.1]), jnp.array([-3.1])), 6.2)


# -- the noise at an episode start (noise.episode_start) ---------------------------------------


def test_stationary_std_is_the_long_run_spread_of_the_ou_noise():
    from lyapunav.training.noise import ou_stationary_std

    spec = NoiseSpec(variance=0.5, variance_decay_rate=0.0, mean=0.2)
    noise = OUNoise(jnp.full((4000,), 0.2), jnp.asarray(0.5))
    keys = jax.random.split(jax.random.key(0), 600)
    for key in keys:  # 600 steps: about 9 time constants of 1 / (0.15 * 0.1) = 67 steps
        noise = ou_noise_step(noise, key, spec, 0.1)
    expected = ou_stationary_std(spec, 0.5, 0.1)
    assert expected == pytest.approx(0.5 * math.sqrt(0.1 / (1 - (1 - 0.015) ** 2)))
    np.testing.assert_allclose(float(jnp.std(noise.value)), expected, rtol=0.05)
    np.testing.assert_allclose(float(jnp.mean(noise.value)), 0.2, atol=0.05)


def test_episode_start_noise_is_the_mean_or_a_stationary_draw():
    from lyapunav.training.noise import episode_start_noise, ou_stationary_std

    noise = OUNoise(jnp.full((20000,), 0.7), jnp.asarray(0.3))
    key = jax.random.key(1)
    mean = NoiseSpec(mean=0.1)
    np.testing.assert_array_equal(
        np.asarray(episode_start_noise(noise, key, mean, 0.1)), np.float32(0.1)
    )
    stationary = NoiseSpec(mean=0.1, episode_start="stationary")
    drawn = np.asarray(episode_start_noise(noise, key, stationary, 0.1))
    # at the current sigma (0.3), not the preset's variance
    np.testing.assert_allclose(drawn.std(), ou_stationary_std(stationary, 0.3, 0.1), rtol=0.03)
    np.testing.assert_allclose(drawn.mean(), 0.1, atol=0.02)


def test_episodes_start_with_stationary_noise_when_asked():
    from lyapunav import Scenario
    from lyapunav.training.noise import ou_stationary_std

    preset = small_preset(**{"agent.noise.episode_start": "stationary"})
    trainer = DDPG(preset, Scenario.paper())
    state = trainer.init_population(list(range(64)))
    spec = preset.agent.noise
    first = np.asarray(state.noise.value)
    # 64 seeds: the first episode's noise is spread, not at the mean
    assert first.std() == pytest.approx(ou_stationary_std(spec, spec.variance, 0.1), rel=0.3)


def test_episodes_start_at_the_noise_mean_by_default(trainer):
    plain = trainer.init_population([0, 1])  # the shape the other tests compile
    np.testing.assert_array_equal(np.asarray(plain.noise.value), trainer.preset.agent.noise.mean)


def test_stationary_noise_needs_a_mean_attraction():
    from lyapunav.errors import PresetError

    with pytest.raises(PresetError, match="stationary"):
        small_preset(
            **{
                "agent.noise.episode_start": "stationary",
                "agent.noise.mean_attraction_constant": 0.0,
            }
        )


def test_clearance_shaping_lowers_the_stored_reward_near_the_obstacles():
    """agent.clearance_*: each stored reward is the scaled, clipped Eq. 13 at the state reached,
    less penalty * (1 - clearance / margin) within the margin (capped at the penalty), computed
    here from the buffer's next observation; without the shaping, only scaled and clipped."""
    from lyapunav import Scenario, dynamics

    shaped = small_preset(
        **{
            "agent.clearance_margin": 0.3,
            "agent.clearance_penalty": 2.0,
            "agent.reward_scale": 0.5,
            "agent.reward_clip": 5.0,
        }
    )
    scenario = Scenario.paper()
    trainer = DDPG(shaped, scenario)
    state, _ = advance(trainer, trainer.init_population([0]), 3)
    data = np.asarray(state.buffer.data[0, : int(state.buffer.size[0])], np.float64)
    xy = data[:, NEXT_OBSERVATION][:, :2]
    clearance = np.asarray(dynamics.obstacle_distance(scenario, xy)) - scenario.collision_distance
    closeness = np.clip(1 - clearance / 0.3, 0, 1)
    expected = np.minimum(0.5 * np.asarray(dynamics.reward(scenario, xy)), 5.0) - 2.0 * closeness
    assert (closeness > 0).sum() >= 5 and (closeness == 0).sum() >= 5
    np.testing.assert_allclose(data[:, REWARD], expected, rtol=1e-5, atol=1e-5)
    plain = DDPG(small_preset(**{"agent.reward_scale": 0.5, "agent.reward_clip": 5.0}), scenario)
    rewards, distances = jnp.asarray([6.0, 14.0, 2.0]), jnp.asarray([0.45, 0.6, 2.0])
    np.testing.assert_allclose(trainer.stored_reward(rewards, distances), [1, 5 - 4 / 3, 1])
    np.testing.assert_allclose(plain.stored_reward(rewards, distances), [3, 5, 1])
