"""The vector environment: reproducible for any thread count and equal to K single
environments, through autoresets (each of Gymnasium's modes) and partial resets."""

from __future__ import annotations

import numpy as np
import pytest

import robust_qrl
from gymnasium.vector import AutoresetMode

K = 5


def play(env, seed, steps, actions):
    obs, info = env.reset(seed=seed)
    out = [obs]
    rewards, done, fid = [], [], []
    for t in range(steps):
        obs, r, term, trunc, info = env.step(actions[t])
        out.append(obs)
        rewards.append(r)
        done.append(term | trunc)
        fid.append(info.get("fidelity"))
    return np.stack(out), np.stack(rewards), np.stack(done), fid


@pytest.mark.parametrize("preset, settings", [("single_qubit_quick", {"delta": 0.5}), ("two_qubit_quick", {"shots": 32})])
def test_vector_env_is_k_single_envs_for_any_thread_count(preset, settings):
    single = robust_qrl.make(preset, **settings)
    steps = 2 * single.horizon + 3  # through one autoreset into the second episode
    rng = np.random.default_rng(0)
    low, high = single.action_space.low, single.action_space.high
    actions = rng.uniform(low, high, size=(steps, K, 1)).astype(np.float32)

    runs = []
    for threads in (1, 2):
        vec = robust_qrl.make_vec(preset, K, threads=threads, **settings)
        assert vec.single_observation_space == single.observation_space
        runs.append(play(vec, 100, steps, actions))
    obs1, rew1, done1, _ = runs[0]
    obs2, rew2, done2, _ = runs[1]
    assert obs1.tobytes() == obs2.tobytes() and rew1.tobytes() == rew2.tobytes()
    assert (done1 == done2).all()

    # Sub-environment i is a single environment reset with seed 100 + i, then reset
    # without a seed when its episode ends (the step after the end plays the reset).
    for i in range(K):
        obs, _ = single.reset(seed=100 + i)
        expect_obs, expect_rew = [obs], []
        ended = False
        for t in range(steps):
            if ended:
                obs, _ = single.reset()
                r, ended = 0.0, False
            else:
                obs, r, term, trunc, _ = single.step(actions[t, i])
                ended = term or trunc
            expect_obs.append(obs)
            expect_rew.append(r)
        assert np.stack(expect_obs).tobytes() == obs1[:, i].tobytes(), i
        assert expect_rew == rew1[:, i].tolist(), i
    # The episodes end together on the last step and the next step resets.
    h = single.horizon
    assert done1[h - 1].all() and not done1[h].any() and not done1[: h - 1].any()


def test_vector_info_and_errors():
    vec = robust_qrl.make_vec("single_qubit_quick", 3)
    with pytest.raises(RuntimeError, match="before reset"):
        vec.step(np.zeros((3, 1), np.float32))
    obs, info = vec.reset(seed=[5, 6, 7])
    assert obs.shape == (3, 2) and info["episode_seed"].tolist() == [5, 6, 7]
    _, _, _, _, info = vec.step(np.zeros((3, 1), np.float32))
    assert info["fidelity"].shape == (3,) and info["_fidelity"].all()
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((2, 1), np.float32))
    with pytest.raises(ValueError, match="seeds"):
        vec.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="num_envs"):
        robust_qrl.make_vec("single_qubit_quick", 0)
    with pytest.raises(ValueError, match="threads must be"):
        robust_qrl.make_vec("single_qubit_quick", 2, threads=0)
    with pytest.raises(ValueError, match="autoreset_mode"):
        robust_qrl.make_vec("single_qubit_quick", 2, autoreset_mode="sometimes")


def test_partial_reset_next_step_matches_single_envs():
    """Sub-environment 1 restarts (seed 7) after 3 steps: the others keep their episodes,
    and from then on each sub-environment ends and autoresets on its own step, exactly as
    a single environment reset where it was."""
    preset, settings = "single_qubit_quick", {"delta": 0.5}
    vec = robust_qrl.make_vec(preset, 3, threads=2, **settings)
    singles = [robust_qrl.make(preset, **settings) for _ in range(3)]
    h = vec.horizon
    rng = np.random.default_rng(1)
    actions = rng.uniform(-5, 5, size=(2 * h + 4, 3, 1)).astype(np.float32)

    obs, _ = vec.reset(seed=[10, 11, 12])
    expect = [s.reset(seed=10 + i)[0] for i, s in enumerate(singles)]
    assert obs.tobytes() == np.stack(expect).tobytes()
    ended = [False] * 3
    for t in range(len(actions)):
        if t == 3:
            before = obs.copy()
            obs, info = vec.reset(seed=[0, 7, 0], options={"reset_mask": np.array([False, True, False])})
            assert obs[[0, 2]].tobytes() == before[[0, 2]].tobytes()
            assert obs[1].tobytes() == singles[1].reset(seed=7)[0].tobytes()
            assert info["_episode_seed"].tolist() == [False, True, False] and info["episode_seed"][1] == 7
        obs, rew, term, trunc, info = vec.step(actions[t])
        for i, s in enumerate(singles):
            if ended[i]:
                o, r, d = s.reset()[0], 0.0, False
            else:
                o, r, te, tr, _ = s.step(actions[t, i])
                d = te or tr
            ended[i] = d
            assert obs[i].tobytes() == o.tobytes(), (t, i)
            assert rew[i] == r and (term[i] | trunc[i]) == d, (t, i)
        if t == h - 1:
            # Sub-environments 0 and 2 end on the horizon; 1, restarted at step 3, not yet.
            assert (term | trunc).tolist() == [True, False, True]
        if t == h + 2:
            assert (term | trunc).tolist() == [False, True, False]


def test_same_step_autoreset_reports_the_final_observation():
    preset = "single_qubit_quick"
    vec = robust_qrl.make_vec(preset, 2, autoreset_mode=AutoresetMode.SAME_STEP)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    singles = [robust_qrl.make(preset) for _ in range(2)]
    vec.reset(seed=20)
    for i, s in enumerate(singles):
        s.reset(seed=20 + i)
    for t in range(vec.horizon):
        a = np.full((2, 1), 0.1 * (t + 1), np.float32)
        obs, rew, term, trunc, info = vec.step(a)
        last = [s.step(a[i]) for i, s in enumerate(singles)]
        assert rew.tolist() == [x[1] for x in last]
    # The last step ended both episodes: the final observations and infos are the single
    # environments' last ones, the returned observations the next episodes' first.
    assert term.all() and info["_final_obs"].all()
    for i, s in enumerate(singles):
        assert info["final_obs"][i].tobytes() == last[i][0].tobytes()
        assert info["final_info"]["fidelity"][i] == last[i][4]["fidelity"]
        assert obs[i].tobytes() == s.reset()[0].tobytes()
    # And the next step plays the new episodes (no empty step in between).
    obs, rew, term, trunc, info = vec.step(np.zeros((2, 1), np.float32))
    assert not info.get("_final_obs", np.zeros(2, bool)).any()
    for i, s in enumerate(singles):
        assert obs[i].tobytes() == s.step(np.zeros(1, np.float32))[0].tobytes()


def test_disabled_autoreset_needs_an_explicit_reset():
    vec = robust_qrl.make_vec("single_qubit_quick", 2, autoreset_mode="Disabled")
    vec.reset(seed=3)
    for _ in range(vec.horizon):
        _, _, term, _, _ = vec.step(np.zeros((2, 1), np.float32))
    assert term.all()
    with pytest.raises(RuntimeError, match=r"sub-environments \[0, 1\] have ended"):
        vec.step(np.zeros((2, 1), np.float32))
    vec.reset(options={"reset_mask": np.array([True, False])})
    with pytest.raises(RuntimeError, match=r"sub-environments \[1\] have ended"):
        vec.step(np.zeros((2, 1), np.float32))
    vec.reset(options={"reset_mask": np.array([False, True])})
    _, _, term, _, info = vec.step(np.zeros((2, 1), np.float32))
    assert not term.any() and info["_fidelity"].all()


def test_reset_mask_errors():
    vec = robust_qrl.make_vec("single_qubit_quick", 3)
    with pytest.raises(RuntimeError, match="full reset first"):
        vec.reset(options={"reset_mask": np.array([True, False, False])})
    vec.reset(seed=0)
    with pytest.raises(TypeError, match="numpy array"):
        vec.reset(options={"reset_mask": [True, False, False]})
    with pytest.raises(ValueError, match="shape"):
        vec.reset(options={"reset_mask": np.array([True, False])})
    with pytest.raises(TypeError, match="dtype"):
        vec.reset(options={"reset_mask": np.array([1, 0, 0])})
    with pytest.raises(ValueError, match="no True"):
        vec.reset(options={"reset_mask": np.zeros(3, bool)})
    with pytest.raises(ValueError, match="unknown reset options"):
        vec.reset(options={"mask": np.ones(3, bool)})


def test_autoreset_seeds_follow_each_sub_environments_generator_over_many_episodes():
    """Seeds are drawn ahead in blocks; over more episodes than a block they are still the
    ones a single environment's later ``reset()`` calls draw."""
    vec = robust_qrl.make_vec("single_qubit_quick", 2, autoreset_mode="SameStep")
    single = [robust_qrl.make("single_qubit_quick") for _ in range(2)]
    vec.reset(seed=7)
    want = [[] for _ in range(2)]
    for i, s in enumerate(single):
        s.reset(seed=7 + i)
        for _ in range(40):
            want[i].append(s.reset()[1]["episode_seed"])
    got = [[] for _ in range(2)]
    zeros = np.zeros((2, 1), np.float32)
    while len(got[0]) < 40:
        _, _, term, _, info = vec.step(zeros)
        if term.any():
            for i in range(2):
                got[i].append(int(info["episode_seed"][i]))
    assert got == want


def test_a_refused_step_draws_no_seeds_and_none_entries_draw_from_the_generator():
    vec = robust_qrl.make_vec("single_qubit_quick", 2)
    single = robust_qrl.make("single_qubit_quick")
    vec.reset(seed=1)
    single.reset(seed=1)
    zeros = np.zeros((2, 1), np.float32)
    vec.step(zeros)
    # Sub-environment 1 restarts, so the two end on different steps.
    vec.reset(seed=[0, 9], options={"reset_mask": np.array([False, True])})
    for _ in range(vec.horizon - 1):
        vec.step(zeros)
    # Sub-environment 0 has ended: this step would reset it while 1 steps, but 1's NaN is
    # refused first, and nothing moves.
    bad = np.array([[0.0], [np.nan]], np.float32)
    with pytest.raises(ValueError, match="finite"):
        vec.step(bad)
    _, _, _, _, info = vec.step(zeros)
    assert info["_episode_seed"].tolist() == [True, False]
    assert info["episode_seed"][0] == single.reset()[1]["episode_seed"]
    # A seed list with None: that sub-environment draws its next seed, the other restarts.
    obs, info = vec.reset(seed=[None, 5])
    assert info["episode_seed"][1] == 5
    assert info["episode_seed"][0] == single.reset()[1]["episode_seed"]
