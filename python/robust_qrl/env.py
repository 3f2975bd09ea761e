"""One environment of a ``qrl`` configuration as a Gymnasium environment."""

from __future__ import annotations

import copy
import os
from collections.abc import Iterable
from typing import Any, TypedDict

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from . import _native
from ._config import build_overrides, resolve_source

#: Episode seeds drawn by ``reset()`` without a seed lie in ``[0, 2**63)``.
SEED_RANGE = 2**63


def decode_obs(raw: bytes, rows: int | None = None) -> NDArray[np.float32]:
    """Observation bytes from the extension (little-endian ``f32``) as a float32 array, a
    writable copy with the very bits the Rust environment produced."""
    obs = np.frombuffer(raw, dtype="<f4").astype(np.float32)
    return obs if rows is None else obs.reshape(rows, -1)


def observation_space(problem: dict[str, Any]) -> spaces.Box:
    """Every observed coordinate is a Pauli expectation (or its estimate, or masking
    noise from ``U(-1, 1)``), so observations lie in ``[-1, 1]``."""
    return spaces.Box(-1.0, 1.0, shape=(problem["obs_dim"],), dtype=np.float32)


def action_space(problem: dict[str, Any]) -> spaces.Box:
    """The problem's duration bounds, as float32."""
    low = np.asarray(problem["action_low"], dtype=np.float32)
    high = np.asarray(problem["action_high"], dtype=np.float32)
    return spaces.Box(low, high, dtype=np.float32)


class StepInfo(TypedDict, total=False):
    """The ``info`` of ``reset`` and ``step``: counters always, metrics where the task
    has them. Privileged: for evaluation and logging, never for the agent."""

    #: Steps taken in this episode (0 after ``reset``).
    t: int
    #: Measurement shots of this episode so far, the first observation included.
    shots: int
    #: Shots spent by this step (or by ``reset``'s first observation).
    shots_this_step: int
    #: Circuits run in this episode so far.
    circuits: int
    #: Circuits run by this step.
    circuits_this_step: int
    #: The episode seed (``reset`` only).
    episode_seed: int
    #: Fidelity with the target state (state-transfer tasks).
    fidelity: float
    #: ``<H0>`` of the unperturbed problem Hamiltonian (QAOA tasks).
    energy: float
    #: The approximation ratio of that energy (QAOA tasks).
    approximation_ratio: float
    #: ``Tr(rho^2)`` of the true state (with decoherence).
    purity: float
    #: The task's headline metric (one of the above).
    metric: float
    #: The perturbation strength drawn for this episode.
    strength: float
    #: Standard errors of the means over quantum trajectories (``env.open_method``).
    fidelity_se: float
    energy_se: float
    approximation_ratio_se: float


#: An observation: float32 Pauli expectations (or estimates), shape ``(obs_dim,)``.
Obs = NDArray[np.float32]


class RobustQrlEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """A ``qrl`` problem (preset or TOML file, with overrides) as a Gymnasium environment.

    Observations are the agent's partial observations, float32 in ``[-1, 1]``; actions
    are durations within the problem's bounds (out-of-bounds actions are clipped, as in
    training; ``qrl rollout`` refuses them unless ``--clip``). The reward is computed from
    observations only. Each episode lasts ``horizon`` steps (the configuration's
    ``env.steps``) and ends with ``terminated=True``; ``truncated`` is always False.

    ``info`` (``StepInfo``) carries what the agent must not see, for evaluation and
    logging: ``t``, ``shots`` and ``circuits`` (this episode so far, the first observation
    included), ``shots_this_step``, ``circuits_this_step`` and, where the task has them,
    ``fidelity``, ``energy``, ``approximation_ratio``, ``purity`` (with decoherence),
    ``metric`` (the headline one) and ``strength`` (the perturbation strength drawn); on
    quantum trajectories also ``fidelity_se``, ``energy_se`` and
    ``approximation_ratio_se``, the standard errors of those means.

    Seeding: ``reset(seed=s)`` plays episode seed ``s``, the one ``qrl rollout --seed s``
    plays, and seeds the generator from which later ``reset()`` calls draw their episode
    seeds; ``options={"episode_seed": s}`` plays seed ``s`` without reseeding it.

    Rendering (``render_mode``): ``"ansi"`` returns the last step as text (observables,
    reward, privileged metrics); ``"rgb_array"`` an image of the observation (one bar per
    observable, on ``[-1, 1]``) above a bar of the headline metric.

    Pickling and copying: an environment pickles as its resolved configuration, its seed
    generator and its episode so far (episode seed and actions), and unpickles by replaying
    that episode, so the copy continues exactly where the original is (SB3's
    ``SubprocVecEnv``, ``copy.deepcopy``, multiprocessing). ``copy.copy`` gives such an
    independent copy too, never one that shares the native state. Where the mismatch
    drifts (``env.mismatch.detuning_drift``) the environment also keeps its past episode
    seeds (8 bytes an episode) and replays their resets, which is the drift walk. An
    environment on a device refuses with ``TypeError``: its state lives in the device
    process.
    """

    metadata: dict[str, Any] = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}

    def __init__(
        self,
        source: str | os.PathLike[str],
        overrides: Iterable[str] | str | None = None,
        render_mode: str | None = None,
        **settings: Any,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        text, is_file = resolve_source(source)
        self._build(_native.Env(text, is_file, build_overrides(overrides, settings)))
        self.render_mode = render_mode

    def _build(self, native: Any) -> None:
        self._native = native
        #: The problem: ``name``, ``obs_dim``, ``act_dim``, ``action_low``, ``action_high``,
        #: ``horizon`` (= ``steps``, the configuration's ``env.steps``), ``n_qubits``,
        #: ``observables``, ``metric``, ``device``, ``drifts`` and ``config_toml`` (the
        #: resolved configuration, as ``qrl show-config`` prints it).
        self.problem: dict[str, Any] = dict(self._native.spec())
        self.problem["steps"] = self.problem["horizon"]
        self.observation_space = observation_space(self.problem)
        self.action_space = action_space(self.problem)
        self.horizon: int = self.problem["horizon"]
        # The episode so far, for pickling and rendering.
        self._episode_seed: int | None = None
        self._actions: list[list[float]] = []
        # Every episode seed so far, kept only where the mismatch drifts (for pickling).
        self._drift_seeds: list[int] = []
        self._last: tuple[Obs, float | None, dict[str, Any]] | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Obs, StepInfo]:
        """Starts an episode and returns its first observation and ``info``.

        ``seed``: play episode seed ``seed`` and reseed the generator of later episode
        seeds; without it the next seed comes from that generator. ``options``:
        ``{"episode_seed": s}`` plays ``s`` without reseeding. Raises ``ValueError`` for
        a negative seed or an unknown option."""
        super().reset(seed=seed)
        options = dict(options or {})
        episode_seed = options.pop("episode_seed", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; known: ['episode_seed']")
        if episode_seed is None:
            episode_seed = seed if seed is not None else self.np_random.integers(0, SEED_RANGE)
        episode_seed = int(episode_seed)
        if episode_seed < 0:
            raise ValueError(f"episode seed {episode_seed} must be >= 0")
        raw, info = self._native.reset(episode_seed)
        info["episode_seed"] = episode_seed
        self._episode_seed, self._actions = episode_seed, []
        if self.problem["drifts"]:
            self._drift_seeds.append(episode_seed)
        obs = decode_obs(raw)
        self._last = (obs, None, info)
        return obs, info  # type: ignore[return-value]

    def step(self, action: NDArray[np.floating[Any]] | float) -> tuple[Obs, float, bool, bool, StepInfo]:
        """Applies ``action`` (one duration, clipped to the bounds) and returns
        ``(observation, reward, terminated, truncated, info)``. Raises ``ValueError`` for
        an action of the wrong shape or not finite, ``RuntimeError`` before ``reset`` or
        after the episode's last step; a failing step leaves the environment as it was."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != self.action_space.shape:
            raise ValueError(
                f"action of shape {np.shape(action)}, the action space is {self.action_space.shape}"
            )
        values = a.tolist()
        raw, reward, terminated, truncated, info = self._native.step(values)
        self._actions.append(values)
        obs = decode_obs(raw)
        self._last = (obs, float(reward), info)
        return obs, float(reward), bool(terminated), bool(truncated), info

    def render(self) -> str | NDArray[np.uint8] | None:  # type: ignore[override]
        """The last ``reset`` or ``step`` as ``render_mode`` asks (``None`` without one,
        or before the first ``reset``)."""
        if self.render_mode is None or self._last is None:
            return None
        obs, reward, info = self._last
        if self.render_mode == "ansi":
            return render_ansi(self.problem, obs, reward, info)
        return render_rgb(obs, info.get("metric"))

    def close(self) -> None:
        # Dropping the native environment ends its device process, if it has one.
        self._native = None  # type: ignore[assignment]
        super().close()

    def __getstate__(self) -> dict[str, Any]:
        if self._native is None:
            raise TypeError("cannot pickle a closed environment")
        if self.problem["device"] is not None:
            raise TypeError(
                f"cannot pickle an environment on the device `{self.problem['device']}`: its "
                "state lives in the device process; pickle a function that makes it instead"
            )
        state = {k: v for k, v in self.__dict__.items() if k not in ("_native", "problem")}
        state["config_toml"] = self.problem["config_toml"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        native = _native.Env(state.pop("config_toml"), False, [], True)
        self._build(native)
        self.__dict__.update(state)
        seed, actions = self._episode_seed, self._actions
        # A drifting mismatch walks one step per episode, each drawn from that episode's
        # seed: the earlier episodes' resets replay the walk.
        for past in self._drift_seeds[:-1]:
            native.reset(past)
        if seed is not None:
            # Replaying the episode: every draw comes from its seed, so this is exact.
            native.reset(seed)
            for values in actions:
                native.step(values)

    def __copy__(self) -> "RobustQrlEnv":
        return copy.deepcopy(self)


def render_ansi(problem: dict[str, Any], obs: Obs, reward: float | None, info: dict[str, Any]) -> str:
    """One line of text per step: ``t``, every observable's value, the reward and the
    privileged metrics."""
    parts = [f"t={info.get('t', 0)}/{problem['horizon']}"]
    parts += [f"<{label}>={value:+.4f}" for label, value in zip(problem["observables"], obs)]
    if reward is not None:
        parts.append(f"reward={reward:+.4f}")
    for key in ("fidelity", "approximation_ratio", "energy", "purity"):
        if key in info:
            parts.append(f"{key}={info[key]:.4f}")
    return " ".join(parts) + "\n"


def render_rgb(obs: Obs, metric: float | None, bar: int = 16, height: int = 64) -> NDArray[np.uint8]:
    """The observation as an image: one ``bar``-pixel-wide column per observable, filled
    from the middle up (positive, blue) or down (negative, red) in proportion to its
    value, over a grey background; below, a green bar the width of the image scaled by
    ``metric`` in ``[0, 1]``."""
    n = max(len(obs), 1)
    img = np.full((height + bar, n * bar, 3), 235, dtype=np.uint8)
    mid = height // 2
    img[mid, :, :] = 120
    for j, v in enumerate(np.clip(obs, -1.0, 1.0)):
        h = int(round(abs(float(v)) * mid))
        cols = slice(j * bar + 2, (j + 1) * bar - 2)
        if v >= 0:
            img[mid - h : mid, cols] = (40, 90, 200)
        else:
            img[mid + 1 : mid + 1 + h, cols] = (200, 60, 40)
    if metric is not None:
        w = int(round(min(max(float(metric), 0.0), 1.0) * img.shape[1]))
        img[height + 2 : height + bar - 2, :w] = (40, 160, 60)
    return img
