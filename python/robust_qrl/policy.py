"""td3 policy files (``policy.safetensors``, written by ``qrl train``) in Python: a
PyTorch module, or a NumPy callable where PyTorch is not installed, that gives the Rust
policy's actions on the same histories.

The network is td3's LSTM-TD3 actor. The memory branch reads the last ``history_len``
(observation, action) pairs before the current step, oldest first: ``mem_pre`` layers
(Linear + ReLU) on each pair, the history encoder, ``mem_after`` layers; the current branch
``cur`` layers on the observation; ``comb`` layers on both concatenated (memory first);
``out``; then ``tanh`` mapped affinely onto the action bounds. The LSTM encoder (PyTorch's
layout and gate order ``i, f, g, o``) is read after the last pair; an empty history reads
one all-zero pair, as td3 does. The MLP encoder (Linear + ReLU) sees the window
right-aligned, the missing slots exact zeros after ``mem_pre``.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

#: The metadata key of a td3 policy file's JSON state.
POLICY_KEY = "td3.policy"
_DIGEST_KEY = "sha256"
_DTYPES = {"F32": np.float32, "F64": np.float64, "U8": np.uint8, "U64": np.uint64}


@dataclass(frozen=True)
class PolicySpec:
    """What a policy file says about its network."""

    obs_dim: int
    act_dim: int
    history_len: int
    hidden: int
    encoder: str
    mem_pre_layers: tuple[int, ...]
    mem_after_layers: tuple[int, ...]
    cur_layers: tuple[int, ...]
    comb_layers: tuple[int, ...]
    low: np.ndarray
    high: np.ndarray
    params: dict[str, Any]


def _digest(tensors: dict[str, np.ndarray], dtypes: dict[str, str], meta: dict[str, str]) -> str:
    # rl-core's digest (Tensors): name, dtype and shape of every tensor in name order with its
    # little-endian bytes, then every other metadata entry in key order.
    h = hashlib.sha256()
    for name in sorted(tensors, key=lambda s: s.encode()):
        t = tensors[name]
        h.update(name.encode() + b"\0" + dtypes[name].encode() + b"\0")
        for d in t.shape:
            h.update(struct.pack("<Q", d))
        h.update(np.ascontiguousarray(t).astype(t.dtype.newbyteorder("<"), copy=False).tobytes())
    for key in sorted((k for k in meta if k != _DIGEST_KEY), key=lambda s: s.encode()):
        h.update(key.encode() + b"\0" + meta[key].encode() + b"\0")
    return h.hexdigest()


def read_policy_file(path: str | os.PathLike[str]) -> tuple[PolicySpec, dict[str, np.ndarray]]:
    """The spec and the actor's weights (float32 arrays by td3's names, ``actor.`` prefix
    removed) of a policy file, its digest checked.

    Raises ``ValueError`` naming the file when it is not a td3 policy file, is corrupt, or
    is of the earlier layout (``policy.ckpt``: convert it with ``qrl upgrade DIR``);
    ``OSError`` when it cannot be read.
    """
    from safetensors import safe_open

    path = os.fspath(path)
    if path.endswith(".ckpt"):
        raise ValueError(
            f"malformed run data in `{path}`: an older layout (a custom binary format); this "
            f"version reads `policy.safetensors`. Convert the run with `qrl upgrade "
            f"{os.path.dirname(path) or '.'}`"
        )
    if not os.path.exists(path):
        raise FileNotFoundError(f"reading `{path}`: no such file")
    try:
        tensors: dict[str, np.ndarray] = {}
        dtypes: dict[str, str] = {}
        with safe_open(path, framework="numpy") as f:
            meta = dict(f.metadata() or {})
            for name in f.keys():
                tensors[name] = f.get_tensor(name)
                dtypes[name] = f.get_slice(name).get_dtype()
    except Exception as e:  # the safetensors package raises its own error types
        raise ValueError(f"malformed run data in `{path}`: not a readable safetensors file ({e})") from e
    if _DIGEST_KEY in meta and _digest(tensors, dtypes, meta) != meta[_DIGEST_KEY]:
        raise ValueError(f"malformed run data in `{path}`: the digest does not match the contents")
    if POLICY_KEY not in meta:
        raise ValueError(f"malformed run data in `{path}`: no `{POLICY_KEY}` metadata (not a td3 policy file)")
    state = json.loads(meta[POLICY_KEY])
    p = state["params"]
    bounds = state["bounds"]
    spec = PolicySpec(
        obs_dim=int(state["obs_dim"]),
        act_dim=len(bounds["low"]),
        history_len=int(p["history_len"]),
        hidden=int(p["hidden"]),
        encoder=str(p.get("encoder", "Lstm")).lower(),
        mem_pre_layers=tuple(p.get("mem_pre_layers", [])),
        mem_after_layers=tuple(p.get("mem_after_layers", [])),
        cur_layers=tuple(p.get("cur_layers", [])),
        comb_layers=tuple(p.get("comb_layers", [])),
        low=np.asarray(bounds["low"], dtype=np.float32),
        high=np.asarray(bounds["high"], dtype=np.float32),
        params=p,
    )
    weights = {
        k.removeprefix("actor."): np.asarray(v, dtype=np.float32) for k, v in tensors.items()
    }
    return spec, weights


def _window(history: np.ndarray, length: int, l: int) -> np.ndarray:
    """The last ``min(length, l)`` pairs of a left-aligned history, oldest first."""
    n = min(length, l)
    return history[length - n : length]


class NumpyPolicy:
    """A td3 policy file as a NumPy callable: ``policy(obs, history, lengths)``.

    ``obs`` is ``[B, obs_dim]`` (or one observation), ``history`` ``[B, T, obs_dim +
    act_dim]``: the pairs ``(o, a)`` before the current step, oldest first, left-aligned;
    ``lengths`` the number of valid pairs per row (default: all ``T``). Only the last
    ``history_len`` pairs count. Returns float32 actions ``[B, act_dim]``.
    """

    def __init__(self, spec: PolicySpec, weights: dict[str, np.ndarray]) -> None:
        self.spec = spec
        self._w = weights

    def _mlp(self, x: np.ndarray, name: str, n: int) -> np.ndarray:
        for k in range(n):
            x = np.maximum(x @ self._w[f"{name}.{k}.weight"].T + self._w[f"{name}.{k}.bias"], 0.0)
        return x.astype(np.float32)

    def _lstm(self, seq: np.ndarray) -> np.ndarray:
        w_ih, w_hh = self._w["lstm.weight_ih_l0"], self._w["lstm.weight_hh_l0"]
        b = self._w["lstm.bias_ih_l0"] + self._w["lstm.bias_hh_l0"]
        hd = self.spec.hidden
        h = np.zeros(hd, dtype=np.float32)
        c = np.zeros(hd, dtype=np.float32)
        sig = lambda z: 1.0 / (1.0 + np.exp(-z))  # noqa: E731
        for x in seq:
            g = w_ih @ x + w_hh @ h + b
            i, f, gg, o = sig(g[:hd]), sig(g[hd : 2 * hd]), np.tanh(g[2 * hd : 3 * hd]), sig(g[3 * hd :])
            c = (f * c + i * gg).astype(np.float32)
            h = (o * np.tanh(c)).astype(np.float32)
        return h

    def _memory(self, pairs: np.ndarray) -> np.ndarray:
        s = self.spec
        d = s.obs_dim + s.act_dim
        if s.encoder == "lstm":
            seq = pairs if len(pairs) else np.zeros((1, d), dtype=np.float32)
            e = self._lstm(self._mlp(seq, "mem_pre", len(s.mem_pre_layers)))
        else:
            x = self._mlp(pairs.reshape(-1, d), "mem_pre", len(s.mem_pre_layers))
            width = s.mem_pre_layers[-1] if s.mem_pre_layers else d
            slots = np.zeros((s.history_len, width), dtype=np.float32)
            if len(x):
                slots[s.history_len - len(x) :] = x
            e = np.maximum(slots.reshape(-1) @ self._w["mlp_enc.weight"].T + self._w["mlp_enc.bias"], 0.0)
        return self._mlp(e[None, :].astype(np.float32), "mem_after", len(s.mem_after_layers))[0]

    def __call__(
        self, obs: np.ndarray, history: np.ndarray | None = None, lengths: Any = None
    ) -> np.ndarray:
        s = self.spec
        obs = np.asarray(obs, dtype=np.float32)
        single = obs.ndim == 1
        obs = obs.reshape(-1, s.obs_dim)
        bsz = obs.shape[0]
        d = s.obs_dim + s.act_dim
        hist = np.zeros((bsz, 0, d), np.float32) if history is None else np.asarray(history, np.float32)
        hist = hist.reshape(bsz, -1, d)
        lens = [hist.shape[1]] * bsz if lengths is None else [int(n) for n in np.asarray(lengths).reshape(-1)]
        z = self._mlp(obs, "cur", len(s.cur_layers))
        if s.history_len > 0:
            mem = np.stack([self._memory(_window(hist[b], lens[b], s.history_len)) for b in range(bsz)])
            z = np.concatenate([mem, z], axis=1)
        z = self._mlp(z, "comb", len(s.comb_layers))
        y = z @ self._w["out.weight"].T + self._w["out.bias"]
        a = (np.tanh(y) * (0.5 * (s.high - s.low)) + 0.5 * (s.low + s.high)).astype(np.float32)
        return a[0] if single else a

    def episode(self) -> "PolicyEpisode":
        """A fresh episode's memory: call ``act(obs)`` once per step."""
        return PolicyEpisode(self, self.spec)

    def predict(
        self,
        observation: np.ndarray,
        state: PredictState | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, PredictState]:
        """Stable-Baselines3's ``predict``, so the policy drops into ``evaluate_policy``:
        the actions for a batch of observations ``[n_envs, obs_dim]`` (or one), and the
        recurrent state to pass back next step (each environment's pairs so far; rows
        with ``episode_start`` restart). The policy is deterministic, as ``qrl eval``
        runs it; ``deterministic=False`` gives the same actions."""
        return _predict(self, self.spec, observation, state, episode_start)


#: SB3's recurrent state of ``predict``: per environment, the pairs so far (a window of
#: the last ``history_len``, left-aligned) and how many of its rows are valid.
PredictState = tuple[np.ndarray, np.ndarray]


def _predict(
    act: Any,
    spec: PolicySpec,
    observation: np.ndarray,
    state: PredictState | None,
    episode_start: np.ndarray | None,
) -> tuple[np.ndarray, PredictState]:
    """SB3's ``predict`` over a batch of environments (see ``NumpyPolicy.predict``)."""
    obs = np.asarray(observation, dtype=np.float32)
    single = obs.ndim == 1
    obs = obs.reshape(-1, spec.obs_dim)
    n = obs.shape[0]
    d = spec.obs_dim + spec.act_dim
    width = max(spec.history_len, 1)
    if state is None:
        hist, lengths = np.zeros((n, width, d), np.float32), np.zeros(n, np.int64)
    else:
        hist, lengths = np.array(state[0], dtype=np.float32), np.array(state[1], dtype=np.int64)
        if hist.shape != (n, width, d) or lengths.shape != (n,):
            raise ValueError(
                f"state of shapes {hist.shape} and {lengths.shape} for {n} observations; "
                f"expected ({n}, {width}, {d}) and ({n},)"
            )
    if episode_start is not None:
        starts = np.asarray(episode_start, dtype=bool).reshape(-1)
        if starts.shape != (n,):
            raise ValueError(f"episode_start of shape {starts.shape} for {n} observations")
        hist[starts] = 0.0
        lengths[starts] = 0
    a = np.asarray(_to_numpy(act(obs, hist, lengths)), dtype=np.float32).reshape(n, spec.act_dim)
    if spec.history_len > 0:
        pair = np.concatenate([obs, a], axis=1)
        full = lengths >= width
        # A full window drops its oldest pair; the others fill their next row.
        hist[full] = np.roll(hist[full], -1, axis=1)
        rows = np.where(full, width - 1, lengths)
        hist[np.arange(n), rows] = pair
        lengths = np.minimum(lengths + 1, width)
    return (a[0] if single else a), (hist, lengths)


class PolicyEpisode:
    """Acts through one episode as ``qrl eval`` does: ``a_t = mu(o_t, h_t)``, then
    ``(o_t, a_t)`` joins the history."""

    def __init__(self, act: Any, spec: PolicySpec) -> None:
        self._act = act
        s = spec
        self._pairs: list[np.ndarray] = []
        self._d = s.obs_dim + s.act_dim
        self._l = s.history_len

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic action for ``obs`` after this episode's pairs so far."""
        obs = np.asarray(obs, dtype=np.float32).reshape(-1)
        pairs = self._pairs[-self._l :] if self._l > 0 else []
        hist = np.stack(pairs)[None] if pairs else np.zeros((1, 0, self._d), np.float32)
        a = np.asarray(_to_numpy(self._act(obs[None], hist)), dtype=np.float32).reshape(-1)
        self._pairs.append(np.concatenate([obs, a]))
        return a


def _to_numpy(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def _torch_policy(spec: PolicySpec, weights: dict[str, np.ndarray]) -> Any:
    import torch
    from torch import nn

    def chain(name: str, d_in: int, widths: tuple[int, ...]) -> tuple[nn.ModuleList, int]:
        layers = nn.ModuleList()
        for w in widths:
            layers.append(nn.Linear(d_in, w))
            d_in = w
        return layers, d_in

    class TD3Policy(nn.Module):
        """A td3 actor as a PyTorch module: ``forward(obs, history=None, lengths=None)``
        with the shapes of ``NumpyPolicy``, on tensors (float32). ``act`` and
        ``episode`` work on NumPy arrays."""

        def __init__(self) -> None:
            super().__init__()
            self.spec = spec
            d = spec.obs_dim + spec.act_dim
            mem_dim = 0
            if spec.history_len > 0:
                self.mem_pre, d_pre = chain("mem_pre", d, spec.mem_pre_layers)
                if spec.encoder == "lstm":
                    self.lstm = nn.LSTM(d_pre, spec.hidden, batch_first=True)
                else:
                    self.mlp_enc = nn.Linear(d_pre * spec.history_len, spec.hidden)
                self.mem_after, mem_dim = chain("mem_after", spec.hidden, spec.mem_after_layers)
            self.cur, cur_dim = chain("cur", spec.obs_dim, spec.cur_layers)
            self.comb, comb_dim = chain("comb", mem_dim + cur_dim, spec.comb_layers)
            self.out = nn.Linear(comb_dim, spec.act_dim)
            self.register_buffer("action_mid", torch.tensor(0.5 * (spec.low + spec.high)))
            self.register_buffer("action_half", torch.tensor(0.5 * (spec.high - spec.low)))

        @staticmethod
        def _mlp(x: torch.Tensor, layers: nn.ModuleList) -> torch.Tensor:
            for layer in layers:
                x = torch.relu(layer(x))
            return x

        def _memory(self, history: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
            s = self.spec
            bsz, t, d = history.shape
            n = torch.clamp(lengths, max=s.history_len)
            width = max(int(n.max()) if bsz else 0, 1)
            # The last n[b] valid pairs of row b, oldest first, left-aligned in `width` slots.
            idx = (lengths - n)[:, None] + torch.arange(width, device=history.device)[None, :]
            valid = torch.arange(width, device=history.device)[None, :] < n[:, None]
            idx = torch.where(valid, idx, torch.zeros_like(idx)).clamp(max=max(t - 1, 0))
            if t == 0:
                win = history.new_zeros((bsz, width, d))
            else:
                win = torch.gather(history, 1, idx[:, :, None].expand(bsz, width, d))
                win = win * valid[:, :, None]
            x = self._mlp(win, self.mem_pre)
            if s.encoder == "lstm":
                out, _ = self.lstm(x)
                # An empty history reads the step on its one zero pair (slot 0).
                last = torch.clamp(n, min=1) - 1
                e = out[torch.arange(bsz, device=x.device), last]
            else:
                slots = x.new_zeros((bsz, s.history_len, x.shape[-1]))
                for b in range(bsz):
                    k = int(n[b])
                    if k:
                        slots[b, s.history_len - k :] = x[b, :k]
                e = torch.relu(self.mlp_enc(slots.reshape(bsz, -1)))
            return self._mlp(e, self.mem_after)

        def forward(
            self,
            obs: torch.Tensor,
            history: torch.Tensor | None = None,
            lengths: torch.Tensor | None = None,
        ) -> torch.Tensor:
            s = self.spec
            single = obs.dim() == 1
            obs = obs.reshape(-1, s.obs_dim).float()
            bsz = obs.shape[0]
            d = s.obs_dim + s.act_dim
            if history is None:
                history = obs.new_zeros((bsz, 0, d))
            history = history.reshape(bsz, -1, d).float()
            if lengths is None:
                lengths = torch.full((bsz,), history.shape[1], dtype=torch.long, device=obs.device)
            lengths = torch.as_tensor(lengths, dtype=torch.long, device=obs.device).reshape(-1)
            z = self._mlp(obs, self.cur)
            if s.history_len > 0:
                z = torch.cat([self._memory(history, lengths), z], dim=1)
            y = self.out(self._mlp(z, self.comb))
            a = torch.tanh(y) * self.action_half + self.action_mid
            return a[0] if single else a

        @torch.no_grad()
        def act(self, obs: np.ndarray, history: np.ndarray | None = None, lengths: Any = None) -> np.ndarray:
            """``forward`` on NumPy arrays, without gradients."""
            h = None if history is None else torch.as_tensor(np.asarray(history, np.float32))
            n = None if lengths is None else torch.as_tensor(np.asarray(lengths))
            return self.forward(torch.as_tensor(np.asarray(obs, np.float32)), h, n).numpy()

        def episode(self) -> PolicyEpisode:
            """A fresh episode's memory: call ``act(obs)`` once per step."""
            return PolicyEpisode(self.act, self.spec)

        def predict(
            self,
            observation: np.ndarray,
            state: PredictState | None = None,
            episode_start: np.ndarray | None = None,
            deterministic: bool = True,
        ) -> tuple[np.ndarray, PredictState]:
            """SB3's ``predict``, as ``NumpyPolicy.predict``."""
            return _predict(self.act, self.spec, observation, state, episode_start)

    module = TD3Policy()
    state = {}
    for name, param in module.state_dict().items():
        if name in ("action_mid", "action_half"):
            state[name] = param
            continue
        key = name
        if key not in weights:
            raise ValueError(f"the policy file has no tensor `actor.{key}` (a network of another layout)")
        if tuple(weights[key].shape) != tuple(param.shape):
            raise ValueError(
                f"`actor.{key}` has shape {weights[key].shape}, the network {tuple(param.shape)}"
            )
        state[name] = torch.from_numpy(weights[key].copy())
    extra = set(weights) - set(module.state_dict())
    if extra:
        raise ValueError(f"the policy file holds tensors the network does not read: {sorted(extra)}")
    module.load_state_dict(state)
    module.eval()
    return module


def _check_names(spec: PolicySpec, weights: dict[str, np.ndarray]) -> None:
    need = {"out.weight", "out.bias"}
    for name, widths in (("cur", spec.cur_layers), ("comb", spec.comb_layers)):
        need |= {f"{name}.{k}.{p}" for k in range(len(widths)) for p in ("weight", "bias")}
    if spec.history_len > 0:
        for name, widths in (("mem_pre", spec.mem_pre_layers), ("mem_after", spec.mem_after_layers)):
            need |= {f"{name}.{k}.{p}" for k in range(len(widths)) for p in ("weight", "bias")}
        if spec.encoder == "lstm":
            need |= {f"lstm.{p}_l0" for p in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")}
        else:
            need |= {"mlp_enc.weight", "mlp_enc.bias"}
    missing = need - set(weights)
    if missing:
        raise ValueError(f"the policy file lacks the tensors {sorted('actor.' + m for m in missing)}")


class LoadedPolicy(Protocol):
    """What ``load_policy`` returns on either backend: a callable on ``(obs, history,
    lengths)`` (NumPy arrays for ``NumpyPolicy``, tensors for the PyTorch module, whose
    ``act`` takes NumPy arrays), an episode stepper and SB3's ``predict``."""

    spec: PolicySpec

    def __call__(self, obs: Any, history: Any = None, lengths: Any = None) -> Any: ...

    def episode(self) -> PolicyEpisode: ...

    def predict(
        self,
        observation: np.ndarray,
        state: PredictState | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, PredictState]: ...


def load_policy(path: str | os.PathLike[str], backend: str = "auto") -> LoadedPolicy:
    """The td3 policy file at ``path`` (``runs/NAME-sSEED/policy.safetensors``) as a
    PyTorch ``nn.Module`` (``backend="torch"``, or ``"auto"`` when PyTorch is installed)
    or a ``NumpyPolicy`` (``"numpy"``, or ``"auto"`` without PyTorch).

    Both take ``(obs, history, lengths)`` and give the Rust policy's actions (to float32
    rounding); ``policy.episode()`` acts through an episode step by step, and
    ``policy.predict(obs, state, episode_start)`` is SB3's, for ``evaluate_policy``.
    """
    spec, weights = read_policy_file(path)
    _check_names(spec, weights)
    if backend not in ("auto", "torch", "numpy"):
        raise ValueError(f"backend must be 'auto', 'torch' or 'numpy', got {backend!r}")
    if backend == "auto":
        try:
            import torch  # noqa: F401

            backend = "torch"
        except ImportError:
            backend = "numpy"
    if backend == "torch":
        return _torch_policy(spec, weights)
    return NumpyPolicy(spec, weights)
