"""What feedback from the observed coordinates can add to robust GRAPE on preset ghz3.

A model-based, privileged estimate, not an agent: a causal linear feedback law

    a_t = clip(c_t + b_t + sum_{s < t} W_t[s] . o_s, -2, 2),   t = 1..18

(`c` robust GRAPE's sequence, `o_s` the observation after step `s`, as the agent sees it)
is trained by Adam on `1 - fidelity`, with exact gradients through a PyTorch copy of the
ghz3 dynamics (the preset's three controls, each perturbed by `d H~` with `H~` drawn as
qenv draws it: diagonal `U(0, 1)`, upper triangle real and imaginary parts `U(0, 1)`;
`d = 0.05`), on batches of fresh perturbations. It knows the model and the perturbation
distribution and is differentiated through the simulator: what no agent that learns from
rewards gets. The learned law is then run, deterministic, through `robust_qrl.make("ghz3")`
on fresh episodes beside robust GRAPE's sequence alone on the same episodes, so the
numbers are those of our environment, not of the PyTorch copy.

    python python/examples/ghz3_feedback_bound.py --iterations 3000 --output FILE.json

`--observables stabilisers` observes all seven GHZ stabilisers and `Y1, Z1` instead of the
preset's five coordinates (`Z1 Z2, Z2 Z3, X1 X2 X3, Y1, Z1`), and `--observables all` all
63 Pauli expectations (the whole state), to see what richer observables add; the environment
is then made with the same `observables` setting.
`--law mlp` adds a small tanh network of the same history to the linear law, to see what
a nonlinear law adds; `--propagator eigh` trains faster with the same map and gradients;
`--steps 27 --schedule docs/data/baselines/robust-grape_ghz3_steps27.json` asks the same of
a longer horizon.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

import robust_qrl

ROOT = Path(__file__).resolve().parents[2]
DT = torch.complex128
DIM = 8
OBSERVABLES = {
    "five": None,  # the preset's own
    "stabilisers": "Z1 Z2, Z2 Z3, Z1 Z3, X1 X2 X3, X1 Y2 Y3, Y1 X2 Y3, Y1 Y2 X3, Y1, Z1",
    # All 63 non-identity Pauli strings: the whole state after every step.
    "all": ", ".join(
        " ".join(f"{p}{q + 1}" for q, p in enumerate(ps) if p != "I")
        for ps in itertools.product("IXYZ", repeat=3)
        if set(ps) != {"I"}
    ),
}
PAULI = {
    "I": torch.eye(2, dtype=DT),
    "X": torch.tensor([[0, 1], [1, 0]], dtype=DT),
    "Y": torch.tensor([[0, -1j], [1j, 0]], dtype=DT),
    "Z": torch.tensor([[1, 0], [0, -1]], dtype=DT),
}


def pauli(sparse: str) -> torch.Tensor:
    """`"X1 Y2"` as an 8x8 matrix, qubit 1 the most significant bit (qsim's convention)."""
    ops = ["I"] * 3
    for term in sparse.split():
        ops[int(term[1:]) - 1] = term[0]
    m = torch.ones(1, 1, dtype=DT)
    for p in ops:
        m = torch.kron(m, PAULI[p])
    return m


# The controls of presets/ghz3.toml, applied in turn, written out (the Python package has no
# Pauli-sum parser); tests/test_feedback_bound.py checks them against the environment.
CONTROLS = torch.stack(
    [
        -pauli("Z1 Z2") - pauli("Z2 Z3"),
        -pauli("X1") - pauli("X2") - pauli("X3"),
        0.5 * pauli("Y1 Y2") + 0.25 * pauli("Z3"),
    ]
)


@dataclass
class Problem:
    """What the copy takes from the environment's resolved configuration."""

    horizon: int
    delta: float
    low: float
    high: float
    target: torch.Tensor
    observables: list[str]
    obs_ops: torch.Tensor

    @classmethod
    def of(cls, env: robust_qrl.RobustQrlEnv) -> "Problem":
        spec = env.problem
        cfg = tomllib.loads(spec["config_toml"])["env"]
        target = torch.tensor([complex(re, im) for re, im in cfg["target"]], dtype=DT)
        return cls(
            horizon=spec["horizon"],
            delta=cfg["delta"],
            low=spec["action_low"][0],
            high=spec["action_high"][0],
            target=target / torch.linalg.vector_norm(target),
            observables=spec["observables"],
            obs_ops=torch.stack([pauli(o) for o in spec["observables"]]),
        )


def make_env(observables: str, **settings) -> robust_qrl.RobustQrlEnv:
    """Preset ghz3 observing `observables` (a key of OBSERVABLES)."""
    if OBSERVABLES[observables] is not None:
        settings["observables"] = OBSERVABLES[observables]
    return robust_qrl.make("ghz3", **settings)


def perturbations(n: int, gen: torch.Generator) -> torch.Tensor:
    """`n` draws of the three `H~_k`, shape (n, 3, 8, 8)."""
    re = torch.rand(n, 3, DIM, DIM, generator=gen, dtype=torch.float64)
    im = torch.rand(n, 3, DIM, DIM, generator=gen, dtype=torch.float64)
    upper = torch.triu(torch.ones(DIM, DIM, dtype=torch.bool), 1)
    m = torch.where(upper, torch.complex(re, im), torch.zeros((), dtype=DT))
    return m + m.conj().transpose(-1, -2) + torch.diag_embed(torch.diagonal(re, dim1=-2, dim2=-1).to(DT))


class LinearFeedback(torch.nn.Module):
    """`a_t = clip(c_t + b_t + W_t . (o_1, ..., o_{t-1}), low, high)`; zero weights play `c`."""

    def __init__(self, schedule: list[float], problem: Problem):
        super().__init__()
        m, horizon = problem.obs_ops.shape[0], problem.horizon
        self.low, self.high = problem.low, problem.high
        self.schedule = torch.tensor(schedule, dtype=torch.float64)
        self.bias = torch.nn.Parameter(torch.zeros(horizon, dtype=torch.float64))
        self.weights = torch.nn.ParameterList(
            [torch.nn.Parameter(torch.zeros(m * t, dtype=torch.float64)) for t in range(horizon)]
        )

    def unclipped(self, t: int, history: torch.Tensor) -> torch.Tensor:
        """The law before clipping; `history`: (n, m t), the observations so far, oldest first."""
        return self.schedule[t] + self.bias[t] + history @ self.weights[t]

    def forward(self, t: int, history: torch.Tensor) -> torch.Tensor:
        """The duration of step `t + 1`, clipped to the bounds."""
        return torch.clamp(self.unclipped(t, history), self.low, self.high)


class MlpFeedback(LinearFeedback):
    """The linear law plus a small tanh network of the whole history so far.

    The network sees the history zero-padded to the horizon and the step as a one-hot
    vector; its last layer starts at zero, so training starts from robust GRAPE's sequence
    as the linear law does. It asks whether a nonlinear law of the same observations gets
    further than the linear one.
    """

    def __init__(self, schedule: list[float], problem: Problem, hidden: int, depth: int):
        super().__init__(schedule, problem)
        m, horizon = problem.obs_ops.shape[0], problem.horizon
        self.width = m * horizon
        layers: list[torch.nn.Module] = []
        width = self.width + horizon
        for _ in range(depth):
            layers += [torch.nn.Linear(width, hidden, dtype=torch.float64), torch.nn.Tanh()]
            width = hidden
        last = torch.nn.Linear(width, 1, dtype=torch.float64)
        torch.nn.init.zeros_(last.weight)
        torch.nn.init.zeros_(last.bias)
        self.net = torch.nn.Sequential(*layers, last)

    def unclipped(self, t: int, history: torch.Tensor) -> torch.Tensor:
        x = torch.zeros(history.shape[0], self.width + self.schedule.numel(), dtype=torch.float64)
        x[:, : history.shape[1]] = history
        x[:, self.width + t] = 1
        return super().unclipped(t, history) + self.net(x)[:, 0]


def rollout(
    policy: LinearFeedback, problem: Problem, pert: torch.Tensor, propagator: str = "expm"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Final fidelities (n,) and the observations after every step (n, m T), oldest first.

    `propagator`: `"expm"` differentiates `matrix_exp(-i a H)`; `"eigh"` diagonalises the
    perturbed controls once per batch (they do not depend on the law) and applies
    `V exp(-i a lambda) V^dagger`, the same map and the same gradient in `a`, faster.
    """
    n = pert.shape[0]
    h = CONTROLS[None] + problem.delta * pert
    if propagator == "eigh":
        with torch.no_grad():
            lam, vec = torch.linalg.eigh(h)
    psi = torch.zeros(n, DIM, dtype=DT)
    psi[:, 0] = 1
    history = torch.zeros(n, 0, dtype=torch.float64)
    for t in range(problem.horizon):
        a = policy(t, history)
        k = t % len(CONTROLS)
        if propagator == "eigh":
            c = torch.einsum("nji,nj->ni", vec[:, k].conj(), psi) * torch.exp(-1j * (a[:, None] * lam[:, k]))
            psi = torch.einsum("nij,nj->ni", vec[:, k], c)
        else:
            u = torch.linalg.matrix_exp(-1j * a[:, None, None].to(DT) * h[:, k])
            psi = torch.einsum("nij,nj->ni", u, psi)
        o = torch.einsum("ni,kij,nj->nk", psi.conj(), problem.obs_ops, psi).real
        # The environment hands the agent float32 observations.
        history = torch.cat([history, o.float().double()], 1)
    return (psi @ problem.target.conj()).abs() ** 2, history


def evaluate(policy: LinearFeedback, env: robust_qrl.RobustQrlEnv, episodes: int, first_seed: int) -> dict:
    """The learned law and robust GRAPE's sequence alone through the environment, same episodes."""
    out = {}
    for name, feedback in [("feedback", True), ("robust_grape", False)]:
        scores = []
        for k in range(episodes):
            obs, _ = env.reset(seed=first_seed + k)
            history = torch.zeros(1, 0, dtype=torch.float64)
            for t in range(env.horizon):
                with torch.no_grad():
                    a = policy(t, history) if feedback else policy.schedule[t : t + 1]
                obs, _, terminated, truncated, info = env.step(np.array([a.item()], np.float32))
                history = torch.cat([history, torch.tensor(obs, dtype=torch.float64)[None]], 1)
            assert terminated and not truncated
            scores.append(float(info["fidelity"]))
        s = np.asarray(scores)
        out[name] = {"n": len(s), "mean": s.mean(), "std": s.std(), "min": s.min()}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--observables", choices=sorted(OBSERVABLES), default="five")
    p.add_argument("--iterations", type=int, default=3000)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--lr", type=float, default=4e-3, help="Adam, cosine decay to 0")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--eval-episodes", type=int, default=1000)
    p.add_argument("--eval-seed", type=int, default=900_000_000)
    p.add_argument("--threads", type=int, default=2, help="torch threads (results depend on it)")
    p.add_argument("--law", choices=["linear", "mlp"], default="linear")
    p.add_argument("--hidden", type=int, default=64, help="width of the mlp law's layers")
    p.add_argument("--depth", type=int, default=2, help="hidden layers of the mlp law")
    p.add_argument("--propagator", choices=["expm", "eigh"], default="expm", help="see rollout()")
    p.add_argument("--steps", type=int, help="horizon instead of the preset's (env.steps)")
    p.add_argument(
        "--schedule",
        default="docs/data/baselines/robust-grape_ghz3.json",
        help="record whose controls_of_best the law starts from (relative to the repository)",
    )
    p.add_argument("--output", required=True)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)

    # The preset's agent batches whole episodes: its history must hold the horizon.
    horizon = {} if a.steps is None else {"steps": a.steps, "agent.history_len": a.steps}
    env = make_env(a.observables, **horizon)
    problem = Problem.of(env)
    schedule = json.loads((ROOT / a.schedule).read_text())["controls_of_best"]
    if len(schedule) != problem.horizon:
        raise SystemExit(f"--schedule has {len(schedule)} durations, the horizon is {problem.horizon}")
    if a.law == "mlp":
        policy = MlpFeedback(schedule, problem, a.hidden, a.depth)
    else:
        policy = LinearFeedback(schedule, problem)
    opt = torch.optim.Adam(policy.parameters(), lr=a.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, a.iterations)
    gen = torch.Generator().manual_seed(a.seed)
    val = perturbations(1000, torch.Generator().manual_seed(a.seed + 10_000))

    curve = []
    t0, c0 = time.perf_counter(), time.process_time()
    for it in range(a.iterations + 1):
        if it % 100 == 0 or it == a.iterations:
            with torch.no_grad():
                f = rollout(policy, problem, val, a.propagator)[0]
            point = {"iteration": it, "trajectories": it * a.batch, "validation_fidelity": f.mean().item(),
                     "wall_s": time.perf_counter() - t0}
            curve.append(point)
            print(json.dumps(point), flush=True)
        if it == a.iterations:
            break
        loss = (1 - rollout(policy, problem, perturbations(a.batch, gen), a.propagator)[0]).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0

    record = {
        "kind": "ghz3_feedback_bound",
        "what": "causal feedback (see law) on robust GRAPE's sequence, trained by backprop through a PyTorch "
                "copy of the ghz3 dynamics (model-based, privileged), evaluated through robust_qrl.make('ghz3')",
        "observables": ", ".join(problem.observables),
        "schedule": f"controls_of_best of {a.schedule}",
        "horizon": problem.horizon,
        "iterations": a.iterations,
        "batch": a.batch,
        "lr": a.lr,
        "seed": a.seed,
        "threads": a.threads,
        "law": a.law if a.law == "linear" else f"mlp, {a.depth} tanh layers of {a.hidden}",
        "propagator": a.propagator,
        "parameters": sum(x.numel() for x in policy.parameters()),
        "train_wall_s": wall,
        "train_cpu_s": cpu,
        "curve": curve,
        "eval_first_seed": a.eval_seed,
        "eval": evaluate(policy, env, a.eval_episodes, a.eval_seed),
        "versions": {"torch": torch.__version__, "numpy": np.__version__},
    }
    Path(a.output).write_text(json.dumps(record, indent=2, default=float) + "\n")
    print(json.dumps(record["eval"], default=float))
    if not math.isfinite(record["eval"]["feedback"]["mean"]):
        raise SystemExit("non-finite fidelity")


if __name__ == "__main__":
    main()
