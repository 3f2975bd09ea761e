"""Type stubs of the compiled extension (``python/src/lib.rs``)."""

from typing import Any

class Env:
    """One environment of a configuration, on the simulator or on its device."""

    def __init__(self, source: str, is_file: bool, overrides: list[str], inline: bool = False) -> None:
        """``inline``: ``source`` is a configuration's TOML text (``qrl show-config``)."""
    def spec(self) -> dict[str, Any]: ...
    def reset(self, seed: int) -> tuple[bytes, dict[str, Any]]: ...
    def step(self, action: list[float]) -> tuple[bytes, float, bool, bool, dict[str, Any]]: ...

class VecEnv:
    """``num_envs`` environments stepped together in Rust."""

    def __init__(
        self,
        source: str,
        is_file: bool,
        overrides: list[str],
        num_envs: int,
        num_threads: int | None = None,
        inline: bool = False,
    ) -> None: ...
    def spec(self) -> dict[str, Any]: ...
    @staticmethod
    def info_keys() -> tuple[list[str], list[str]]:
        """The rows of ``advance``'s integer and float info blocks."""
    def advance(self, actions: bytes, stepping: bytes, resetting: bytes, seeds: bytes) -> bytearray:
        """One vector step: environment ``i`` restarts with ``seeds[i]`` where
        ``resetting[i]``, else steps with ``actions[i]`` where ``stepping[i]`` (``f64``,
        ``u8``, ``u8`` and ``u64`` little-endian, one per environment). Returns one
        writable buffer: rewards ``f64 [n]``, the integer info block ``i64 [key][n]``, the
        float info block ``f64 [key][n]`` (0 where absent), the observations ``f32`` of the
        touched environments in index order, then ``terminated``, ``truncated`` and the
        float block's presence mask, ``u8``. Untouched environments' entries are zero;
        reset ones carry their first observation and info with reward and flags zero."""

def policy_actions(
    path: str, observations: list[list[float]], histories: list[list[list[float]]]
) -> list[list[float]]: ...
def presets_list() -> list[tuple[str, str]]: ...
def show_config(source: str, is_file: bool, overrides: list[str]) -> str: ...
def feedback_grape(
    source: str,
    is_file: bool,
    overrides: list[str],
    schedule: list[float],
    iterations: int,
    batch: int,
    learning_rate: float,
    seed: int,
    validation: int,
    exact_training: bool,
    threads: int | None,
) -> str: ...
def linear_pg(
    source: str,
    is_file: bool,
    overrides: list[str],
    schedule: list[float] | None,
    iterations: int,
    pairs: int,
    sigma: float,
    learning_rate: float,
    memory: int | None,
    common_draws: bool,
    centre: bool,
    seed: int,
    validation: int,
    validate_every: int,
    threads: int | None,
) -> str: ...
def train(
    source: str,
    is_file: bool,
    overrides: list[str],
    run_dir: str,
    evaluate: bool,
    resume: bool,
) -> str: ...
def compare(
    source: str,
    is_file: bool,
    overrides: list[str],
    methods: list[str],
    runs: list[str],
    test_seed: int,
    trajectories: int,
    reference: str | None,
) -> str: ...
