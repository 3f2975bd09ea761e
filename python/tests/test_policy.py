"""``load_policy``: a policy file written by a short ``qrl train`` run, in PyTorch and in
NumPy, against the Rust policy (``_native.policy_actions``) on the same histories."""

from __future__ import annotations

import numpy as np
import pytest

import robust_qrl
from robust_qrl import _native
from conftest import require, run_qrl

# A few trajectories and updates: enough to move the weights off their initial values.
TINY = [
    "train.trajectories=6",
    "train.epoch_trajectories=3",
    "train.start_steps=40",
    "train.update_after=40",
    "train.update_every=20",
    "seed=5",
]
VARIANTS = {
    "lstm": [],
    "mlp": ["agent.encoder=Mlp", "agent.batching=windows", "agent.history_len=4"],
    "memoryless": ["agent.history_len=0", "agent.batching=windows"],
}


@pytest.fixture(scope="module", params=sorted(VARIANTS))
def policy_file(request, qrl_bin, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp(f"run-{request.param}") / "run"
    sets = [a for s in TINY + VARIANTS[request.param] for a in ("--set", s)]
    run_qrl(
        qrl_bin, "train", "--preset", "single_qubit_quick", *sets,
        "--run-dir", str(run_dir), "--no-eval", "--quiet",
    )
    return run_dir / "policy.safetensors"


def histories(spec, rng, batch):
    d = spec.obs_dim + spec.act_dim
    lengths = rng.integers(0, spec.history_len + 4, size=batch)
    lengths[:3] = [0, 1, spec.history_len + 3]
    t = int(lengths.max())
    hist = np.zeros((batch, t, d), np.float32)
    for b, n in enumerate(lengths):
        hist[b, :n, : spec.obs_dim] = rng.uniform(-1, 1, (n, spec.obs_dim))
        hist[b, :n, spec.obs_dim :] = rng.uniform(spec.low, spec.high, (n, spec.act_dim))
    obs = rng.uniform(-1, 1, (batch, spec.obs_dim)).astype(np.float32)
    return obs, hist, lengths


def native(path, obs, hist, lengths):
    pairs = [hist[b, :n].tolist() for b, n in enumerate(lengths)]
    return np.asarray(_native.policy_actions(str(path), obs.tolist(), pairs), np.float32)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_load_policy_gives_the_rust_actions(policy_file, backend):
    if backend == "torch":
        torch = require("torch", "QRL_REQUIRE_SB3")
    policy = robust_qrl.load_policy(policy_file, backend=backend)
    spec = policy.spec
    rng = np.random.default_rng(1)
    obs, hist, lengths = histories(spec, rng, 40)
    want = native(policy_file, obs, hist, lengths)
    if backend == "torch":
        assert isinstance(policy, torch.nn.Module)
        got = policy(torch.from_numpy(obs), torch.from_numpy(hist), torch.from_numpy(lengths)).detach().numpy()
    else:
        got = policy(obs, hist, lengths)
    assert got.shape == want.shape == (40, spec.act_dim)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    # The weights moved: the actions differ across histories.
    if spec.history_len > 0:
        assert np.ptp(want[:, 0]) > 0


def test_an_episode_acts_as_the_rust_policy(policy_file):
    policy = robust_qrl.load_policy(policy_file)
    env = robust_qrl.make("single_qubit_quick", delta=0.1)
    obs, _ = env.reset(seed=2)
    episode, pairs = policy.episode(), []
    for _ in range(env.horizon):
        a = episode.act(obs)
        d = policy.spec.obs_dim + policy.spec.act_dim
        hist = np.asarray(pairs, np.float32).reshape(1, len(pairs), d)
        want = native(policy_file, obs[None], hist, [len(pairs)])
        np.testing.assert_allclose(a, want[0], rtol=0, atol=1e-5)
        pairs.append(np.concatenate([obs, want[0]]))
        obs, *_ = env.step(a)


def test_bad_policy_files_are_value_errors(policy_file, tmp_path):
    data = bytearray(policy_file.read_bytes())
    data[-3] ^= 0x40
    bad = tmp_path / "policy.safetensors"
    bad.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="digest"):
        robust_qrl.load_policy(bad)
    with pytest.raises(ValueError):
        _native.policy_actions(str(bad), [[0.0, 0.0]], [[]])
    old = tmp_path / "policy.ckpt"
    old.write_bytes(b"old")
    with pytest.raises(ValueError, match="qrl upgrade"):
        robust_qrl.load_policy(old)
    with pytest.raises(FileNotFoundError):
        robust_qrl.load_policy(tmp_path / "none.safetensors")
    with pytest.raises(ValueError, match="pair"):
        _native.policy_actions(str(policy_file), [[0.0, 0.0]], [[[0.0]]])
