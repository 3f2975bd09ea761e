"""robust_qrl: the environments of robust-qrl (robust quantum control by reinforcement
learning from partial observations) as Gymnasium environments, stepped in Rust, and the
policies ``qrl train`` writes as PyTorch modules.

>>> import robust_qrl
>>> env = robust_qrl.make("single_qubit_quick", delta=0.1)
>>> obs, info = env.reset(seed=1)
>>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

Every shipped preset is also registered with Gymnasium as ``robust_qrl/NAME-v0``, with a
vector entry point, so ``gymnasium.make_vec`` gives the Rust-batched environments:

>>> import gymnasium
>>> env = gymnasium.make("robust_qrl/single_qubit_quick-v0", delta=0.1)
>>> envs = gymnasium.make_vec("robust_qrl/single_qubit_quick-v0", num_envs=64, delta=0.1)

Stable-Baselines3: ``make_vec_env("robust_qrl/NAME-v0", n_envs=8)`` (with
``SubprocVecEnv``, whose workers are fresh interpreters, the id
``"robust_qrl:robust_qrl/NAME-v0"``, ``gym_id(NAME, importing=True)``) or
``robust_qrl.sb3.RobustQrlSb3VecEnv`` (the batched step as an SB3 ``VecEnv``); a policy
from ``load_policy`` has SB3's ``predict``, for ``evaluate_policy``.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterable, Mapping
from typing import Any

from gymnasium.vector import AutoresetMode

from . import _native
from .env import RobustQrlEnv, StepInfo
from .policy import LoadedPolicy, NumpyPolicy, PolicyEpisode, PolicySpec, load_policy, read_policy_file
from .vector import RobustQrlVectorEnv
from ._config import build_overrides, resolve_source, toml_value

__all__ = [
    "LoadedPolicy",
    "NumpyPolicy",
    "PolicyEpisode",
    "PolicySpec",
    "RobustQrlEnv",
    "RobustQrlVectorEnv",
    "StepInfo",
    "GYM_NAMESPACE",
    "compare",
    "feedback_grape",
    "gym_id",
    "linear_pg",
    "load_policy",
    "make",
    "make_vec",
    "presets",
    "read_policy_file",
    "show_config",
    "train",
]

__version__ = "0.1.0"

#: The Gymnasium namespace of the presets: ``gymnasium.make("robust_qrl/NAME-v0")``.
GYM_NAMESPACE = "robust_qrl"


def make(
    source: str | os.PathLike[str],
    overrides: Iterable[str] | str | None = None,
    **settings: Any,
) -> RobustQrlEnv:
    """The environment of a shipped preset (``"single_qubit_quick"``, see ``presets()``) or
    a TOML configuration file (any path, or a name ending in ``.toml``), as ``qrl`` builds
    it.

    ``settings`` are ``qrl --set`` overrides: a bare key is a field of ``[env]``
    (``delta=0.1`` is ``--set env.delta=0.1``, ``observables="X, Y, Z"``, ``t1=100``), a
    dotted key is used as it is (``**{"env.shots": 1000}``); ``device="COMMAND"`` and
    ``device_timeout=SECONDS`` put a device behind the environment (``qrl --device``).
    ``overrides`` are further ``"key=value"`` strings in ``--set`` syntax, applied first.

    Raises ``ValueError`` with ``qrl``'s message for an unknown preset, key or bad value.
    """
    return RobustQrlEnv(source, overrides, **settings)


def make_vec(
    source: str | os.PathLike[str],
    num_envs: int,
    overrides: Iterable[str] | str | None = None,
    threads: int | None = None,
    autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    **settings: Any,
) -> RobustQrlVectorEnv:
    """``num_envs`` environments of one configuration (arguments as for ``make``) as a
    Gymnasium ``VectorEnv`` stepped in Rust on ``threads`` threads (``None``: rayon's
    global pool, ``RAYON_NUM_THREADS``; ``qrl --threads``); the results do not depend on
    the thread count. The in-process simulator only (no device). ``autoreset_mode``:
    Gymnasium's ``NEXT_STEP`` (default), ``SAME_STEP`` or ``DISABLED`` (the enum, its value
    or its name in any case); partial resets with ``reset(options={"reset_mask": mask})``.
    See ``RobustQrlVectorEnv`` for seeding, autoreset and partial resets. ``num_threads``
    is accepted as the deprecated name of ``threads``."""
    return RobustQrlVectorEnv(source, num_envs, overrides, threads, autoreset_mode, **settings)


def presets() -> dict[str, str]:
    """Every shipped preset's name and one-line description (``qrl presets``)."""
    return dict(_native.presets_list())


def show_config(
    source: str | os.PathLike[str],
    overrides: Iterable[str] | str | None = None,
    **settings: Any,
) -> str:
    """The resolved configuration as TOML (``qrl show-config``), arguments as for
    ``make``; a file that ``make`` and ``qrl --config`` accept."""
    text, is_file = resolve_source(source)
    return _native.show_config(text, is_file, build_overrides(overrides, settings))


def feedback_grape(
    source: str | os.PathLike[str],
    schedule: Iterable[float],
    overrides: Iterable[str] | str | None = None,
    *,
    iterations: int = 3000,
    batch: int = 256,
    learning_rate: float = 4e-3,
    seed: int = 1,
    validation: int = 1000,
    exact_training: bool = False,
    threads: int | None = None,
    **settings: Any,
) -> dict[str, Any]:
    """Feedback GRAPE (``qrl feedback-grape``) on the problem of ``source`` (arguments as
    for ``make``): a causal linear law on the observables, trained on ``schedule`` (one
    duration per step, e.g. robust GRAPE's ``controls_of_best``) with the model's exact
    gradients over fresh perturbations, then run through the environment beside the
    schedule alone, doing nothing and random durations on the evaluation's perturbations.

    Model-based and privileged, as robust GRAPE is: a reference for what feedback from
    these observables can add. Returns the record ``qrl feedback-grape --output`` writes
    (``eval``, ``curve``, ``law``, ...). With ``shots`` set the law trains on observations
    with that shot noise, unless ``exact_training``. ``threads``: ``None`` for every core;
    the numbers do not depend on it. Raises ``ValueError`` with ``qrl``'s message for a bad problem,
    setting or schedule."""
    import json

    text, is_file = resolve_source(source)
    record = _native.feedback_grape(
        text,
        is_file,
        build_overrides(overrides, settings),
        [float(a) for a in schedule],
        iterations,
        batch,
        learning_rate,
        seed,
        validation,
        exact_training,
        threads,
    )
    return json.loads(record)


def linear_pg(
    source: str | os.PathLike[str],
    overrides: Iterable[str] | str | None = None,
    *,
    schedule: Iterable[float] | None = None,
    iterations: int = 3000,
    pairs: int = 256,
    sigma: float = 0.02,
    learning_rate: float = 4e-3,
    memory: int | None = None,
    fresh_draws: bool = False,
    uncentred: bool = False,
    seed: int = 1,
    validation: int = 200,
    validate_every: int = 100,
    threads: int | None = None,
    **settings: Any,
) -> dict[str, Any]:
    """The model-free linear feedback agent (``qrl linear-pg``) on the environment of
    ``source`` (arguments as for ``make``): a causal linear law on the observation history,
    trained by antithetic policy gradient from observations and rewards alone, then
    evaluated beside doing nothing and random actions on the evaluation's perturbations.

    With ``schedule`` (one duration per step, e.g. robust GRAPE's ``controls_of_best``; it
    replaces ``action_offset``) or ``action_offset`` it learns corrections to that
    sequence. Returns the record
    ``qrl linear-pg --output`` writes (``eval``, ``curve``, ``policy``, ``shots_used``, ...).
    The keywords are ``qrl linear-pg``'s flags: ``fresh_draws=True`` (``--fresh-draws``)
    draws the second episode of each pair afresh; ``uncentred=True`` (``--uncentred``)
    feeds the raw observations; ``learning_rate`` is ``--learning-rate``. ``threads``:
    ``None`` for every core; the numbers do not depend on it. The earlier keywords
    ``common_draws`` and ``centre`` (their negations) are accepted with a
    ``DeprecationWarning``. Raises ``ValueError`` with ``qrl``'s message for a bad problem
    or setting."""
    import json

    for old, new in (("common_draws", "fresh_draws"), ("centre", "uncentred")):
        if old in settings:
            if (fresh_draws if new == "fresh_draws" else uncentred):
                raise TypeError(f"`{old}` is the deprecated name of `{new}` (negated): give `{new}` only")
            warnings.warn(
                f"`{old}` is deprecated: use `{new}={not settings[old]}`",
                DeprecationWarning,
                stacklevel=2,
            )
            value = not settings.pop(old)
            if old == "common_draws":
                fresh_draws = value
            else:
                uncentred = value

    text, is_file = resolve_source(source)
    record = _native.linear_pg(
        text,
        is_file,
        build_overrides(overrides, settings),
        None if schedule is None else [float(a) for a in schedule],
        iterations,
        pairs,
        sigma,
        learning_rate,
        memory,
        not fresh_draws,
        not uncentred,
        seed,
        validation,
        validate_every,
        threads,
    )
    return json.loads(record)


def _method_overrides(method: str | Mapping[str, Any] | None) -> list[str]:
    """``method.*`` overrides: a kind (``"robust-grape"``) or a mapping with ``kind``."""
    if method is None:
        return []
    if isinstance(method, str):
        method = {"kind": method}
    if "kind" not in method:
        raise TypeError("a method mapping needs its `kind`")
    return [f"method.{k}={toml_value(v)}" for k, v in method.items()]


def train(
    source: str | os.PathLike[str],
    run_dir: str | os.PathLike[str],
    overrides: Iterable[str] | str | None = None,
    *,
    method: str | Mapping[str, Any] | None = None,
    evaluate: bool = True,
    resume: bool = False,
    **settings: Any,
) -> dict[str, Any]:
    """Trains the problem's method into ``run_dir`` (``qrl train --run-dir``), arguments as
    for ``make``; returns the summary (``summary.json``: ``eval``, ``budget``, ...).

    ``method`` is the ``[method]`` table: a kind (``"robust-grape"``, ``"grape"``,
    ``"feedback-grape"``, ``"linear-pg"``, ``"td3"``) or a mapping such as
    ``{"kind": "robust-grape", "runs": 50}``; absent, the configuration's own (TD3 by
    default, configured by ``agent.*`` and ``train.*`` keys). Every method writes the same
    run directory: ``config.toml``, the policy, ``eval.json``, ``summary.json``. Raises
    ``ValueError`` with ``qrl``'s message for a bad problem or setting."""
    import json

    text, is_file = resolve_source(source)
    over = build_overrides(overrides, settings) + _method_overrides(method)
    return json.loads(_native.train(text, is_file, over, os.fspath(run_dir), evaluate, resume))


def compare(
    source: str | os.PathLike[str],
    overrides: Iterable[str] | str | None = None,
    *,
    methods: Iterable[str] = ("do-nothing", "random", "grape", "robust-grape"),
    runs: Iterable[str | os.PathLike[str]] = (),
    test_seed: int = 20211130,
    trajectories: int = 1000,
    reference: str | None = None,
    **settings: Any,
) -> dict[str, Any]:
    """The paired scoreboard (``qrl compare --json``) on the problem of ``source``
    (arguments as for ``make``): every method in ``methods`` (names, or TOML files with a
    ``[method]`` table) trained here and every run directory in ``runs``, scored on the
    same ``trajectories`` test episodes from ``test_seed`` (refused when a run used it).
    Each row has the mean with its standard error, median, 5th percentile, worst, the
    paired difference to the reference (the row labelled ``reference``, else the best
    model-based open loop) with its verdict (``win``, ``loss``, ``level`` at 95 %) and the
    method's budget."""
    import json

    text, is_file = resolve_source(source)
    record = _native.compare(
        text,
        is_file,
        build_overrides(overrides, settings),
        list(methods),
        [os.fspath(r) for r in runs],
        test_seed,
        trajectories,
        reference,
    )
    return json.loads(record)


def gym_id(preset: str, importing: bool = False) -> str:
    """The Gymnasium id of a shipped preset: ``robust_qrl/NAME-v0``; with ``importing``,
    ``robust_qrl:robust_qrl/NAME-v0``, which makes ``gymnasium.make`` import this package
    first: the id to give a fresh interpreter (SB3's ``SubprocVecEnv``, whose workers
    start by spawning)."""
    name = f"{GYM_NAMESPACE}/{preset}-v0"
    return f"robust_qrl:{name}" if importing else name


def _register_presets() -> None:
    """Registers every shipped preset with Gymnasium, so that
    ``gymnasium.make(gym_id(name), **settings)`` builds ``make(name, **settings)``."""
    import gymnasium

    for name in presets():
        env_id = gym_id(name)
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="robust_qrl.env:RobustQrlEnv",
                vector_entry_point="robust_qrl.vector:RobustQrlVectorEnv",
                kwargs={"source": name},
            )


_register_presets()
