#!/usr/bin/env python3
"""A reference device for robust-qrl: Qiskit Aer behind the JSON-lines device protocol.

It plays the part of an experiment. The environment (the `qrl` tool, or any program using
the qdevice crate) starts it as a child process, states the problem in a handshake, and then
asks it to start episodes, apply controls and measure Pauli observables. What makes it a
device rather than a copy of the in-process simulator:

* its own hidden perturbation: each episode runs `H_k + d H~_k` with `H~_k` drawn by this
  process (from `--seed` and the episode seed), never told to the environment;
* destructive measurement: every `measure` builds circuits that prepare the initial state,
  replay all the episode's steps so far and measure, one circuit per observable, and runs
  them on Aer; the shots and circuits are reported back;
* noise: T1/T2 relaxation during every step (the exact Lindblad channel of the step's
  Hamiltonian and duration, or, with `--split`, Aer's thermal-relaxation error after the
  unitary) and symmetric readout error on every measured qubit.

With noise off and exact expectations it reproduces the in-process simulator to rounding,
given the same perturbation (the `start` message may carry one for conformance tests).

Fault injection for tests of the environment's error handling: with the environment
variable AER_DEVICE_EXIT_AFTER=N set, the device exits (status 17) on request N + 1.

Protocol: docs/device-protocol.md. Usage:

    python3 devices/qiskit_aer/device.py [--t1 T1] [--t2 T2] [--readout P] [--seed S]
                                         [--delta D] [--detuning D] [--amplitude A]
                                         [--zz Z] [--drift S] [--split] [--no-privileged]

Model mismatch, each off by default: control k runs as
a_k H_k + d H~_k + sum_q (delta_q + w_q) Z_q + zz sum_q Z_q Z_{q+1}, with a_k from
--amplitude, delta_q from --detuning, w_q a Gaussian random walk of step --drift per episode
(a slow drift of the detuning), and d from --delta when given (a strength other than the
problem's). qenv's `MismatchParams` (`env.mismatch.*`) is the same model in process.
"""

import argparse
import json
import os
import sys

import numpy as np
import scipy.linalg

from qiskit import QuantumCircuit
from qiskit.circuit.library import UnitaryGate
from qiskit.quantum_info import SuperOp
from qiskit_aer import AerSimulator
from qiskit_aer.library import SetDensityMatrix
from qiskit_aer.noise import NoiseModel, ReadoutError, thermal_relaxation_error

PROTOCOL = 1


class DeviceError(Exception):
    """A request this device refuses; the message goes back to the environment."""


def complex_array(pairs, shape=None):
    a = np.asarray(pairs, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2:
        raise DeviceError("complex numbers travel as [re, im] pairs")
    z = a[:, 0] + 1j * a[:, 1]
    return z if shape is None else z.reshape(shape)


def per_qubit(value, n, name):
    """One time per qubit (qubit 1 first) from a number or a comma-separated list."""
    parts = per_item(value, n, name, "qubits", None)
    for p in parts:
        if p is not None and not p > 0:
            raise DeviceError(f"--{name} must be > 0, got {p}")
    return parts


def per_item(value, n, name, what, default):
    """One finite value per qubit or control from a number or a comma-separated list."""
    if value is None:
        return [default] * n
    parts = [float(x) for x in str(value).split(",")]
    if len(parts) == 1:
        parts = parts * n
    if len(parts) != n:
        raise DeviceError(f"--{name} has {len(parts)} values for {n} {what}")
    for p in parts:
        if not np.isfinite(p):
            raise DeviceError(f"--{name} must be finite, got {p}")
    return parts


def pauli_matrix(label):
    """The matrix of a dense Pauli label, qubit 1 first (the most significant bit)."""
    single = {
        "I": np.eye(2),
        "X": np.array([[0, 1], [1, 0]]),
        "Y": np.array([[0, -1j], [1j, 0]]),
        "Z": np.diag([1.0, -1.0]),
    }
    m = np.array([[1.0 + 0j]])
    for c in label:
        if c not in single:
            raise DeviceError(f"`{label}` is not a Pauli label of I, X, Y, Z")
        m = np.kron(m, single[c])
    return m


def lowering_on(j, n):
    """|0><1| on qubit j (0-based from the left: qubit 1 is j = 0)."""
    ops = [np.eye(2)] * n
    ops[j] = np.array([[0, 1], [0, 0]])
    m = np.array([[1.0 + 0j]])
    for o in ops:
        m = np.kron(m, o)
    return m


def z_on(j, n):
    ops = [np.eye(2)] * n
    ops[j] = np.diag([1.0, -1.0])
    m = np.array([[1.0 + 0j]])
    for o in ops:
        m = np.kron(m, o)
    return m


class Device:
    def __init__(self, args):
        self.args = args
        self.rng_seed = args.seed

    # -- handshake ---------------------------------------------------------------------
    def hello(self, msg):
        if msg.get("protocol") != PROTOCOL:
            raise DeviceError(f"this device speaks protocol {PROTOCOL}, not {msg.get('protocol')}")
        p = msg["problem"]
        n = int(p["n_qubits"])
        dim = 2**n
        self.n = n
        self.dim = dim
        self.controls = [complex_array(c["matrix"], (dim, dim)) for c in p["controls"]]
        self.cost = complex_array(p["cost"]["matrix"], (dim, dim)) if p.get("cost") else None
        self.delta = self.args.delta if self.args.delta is not None else float(p["delta"])
        self.delta_low = None if self.args.delta is not None else p.get("delta_low")
        self.delta_power = float(p.get("delta_power") or 1.0)
        if not (np.isfinite(self.delta_power) and self.delta_power > 0):
            raise DeviceError(f"delta_power must be finite and > 0, got {self.delta_power}")
        t1 = per_qubit(self.args.t1, n, "t1")
        t2 = per_qubit(self.args.t2, n, "t2")
        self.rates = []
        for q in range(n):
            g1 = 0.0 if t1[q] is None else 1.0 / t1[q]
            if t2[q] is None:
                gphi = 0.0
            else:
                if t1[q] is not None and t2[q] > 2 * t1[q]:
                    raise DeviceError(f"qubit {q + 1}: T2 = {t2[q]} exceeds 2 T1 = {2 * t1[q]}")
                gphi = max(1.0 / t2[q] - (0.5 * g1), 0.0)
            self.rates.append((g1, gphi))
        self.t1 = t1
        self.t2 = t2
        # Model mismatch: what this device does that the stated problem does not say.
        self.detuning = per_item(self.args.detuning, n, "detuning", "qubits", 0.0)
        self.amplitude = per_item(self.args.amplitude, len(self.controls), "amplitude",
                                  "controls", 1.0)
        self.zz = float(self.args.zz)
        self.drift = float(self.args.drift)
        if not np.isfinite(self.zz):
            raise DeviceError(f"--zz must be finite, got {self.zz}")
        if self.zz != 0 and n < 2:
            raise DeviceError("--zz couples neighbouring qubits: the problem has one qubit")
        if not (np.isfinite(self.drift) and self.drift >= 0):
            raise DeviceError(f"--drift must be finite and >= 0, got {self.drift}")
        # The drift's random walk: its own generator, one step per episode started.
        self.drift_rng = np.random.default_rng([self.args.seed, 2])
        self.drift_offset = np.zeros(n)
        self.open = any(g1 > 0 or gp > 0 for g1, gp in self.rates)
        self.readout = float(self.args.readout)
        if not (0.0 <= self.readout <= 0.5):
            raise DeviceError(f"--readout must be in [0, 0.5], got {self.readout}")
        self.noise_model = None
        if self.readout > 0:
            self.noise_model = NoiseModel()
            e = self.readout
            self.noise_model.add_all_qubit_readout_error(ReadoutError([[1 - e, e], [e, 1 - e]]))
        self.sim = AerSimulator(method="density_matrix", noise_model=self.noise_model)
        # One generator for the seeds of all shot batches: fresh noise for every batch,
        # the same sequence for the same --seed.
        self.shot_rng = np.random.default_rng([self.args.seed, 1])
        self.sim_exact = AerSimulator(method="density_matrix")
        self.episode = None
        return {
            "protocol": PROTOCOL,
            "name": "qiskit-aer" + (" (noisy)" if self.open or self.readout > 0 else ""),
            "n_qubits": n,
            "n_controls": len(self.controls),
            "exact": True,
            "shots": True,
            "privileged": not self.args.no_privileged,
            "observables": None,
        }

    # -- episodes ----------------------------------------------------------------------
    def draw_perturbation(self, seed):
        """The device's own H~_k, from its own generator, with qsim's law
        (`qsim::HermitianMatrix::random_perturbation`): U(0,1) diagonal; above it, entry
        (i, j), i < j, is re + i im with re, im ~ U(0,1) (so the imaginary parts above the
        diagonal have mean +1/2), and (j, i) its conjugate. A spread's strength is
        low + (delta - low) u^(1/k), k the problem's `delta_power` (qenv's law)."""
        rng = np.random.default_rng([self.rng_seed, seed])
        out = []
        for _ in self.controls:
            m = np.zeros((self.dim, self.dim), dtype=complex)
            for i in range(self.dim):
                m[i, i] = rng.random()
            for i in range(self.dim):
                for j in range(i + 1, self.dim):
                    re, im = rng.random(), rng.random()
                    m[i, j] = re + 1j * im
                    m[j, i] = re - 1j * im
            out.append(m)
        strength = self.delta
        if self.delta_low is not None:
            u = rng.random()
            if self.delta_power != 1.0:
                u = u ** (1.0 / self.delta_power)
            strength = self.delta_low + (self.delta - self.delta_low) * u
        return strength, out

    def start(self, msg):
        if not hasattr(self, "controls"):
            raise DeviceError("`hello` first")
        initial = complex_array(msg["initial"])
        if initial.shape != (self.dim,):
            raise DeviceError(f"the initial state has {initial.shape[0]} amplitudes, not {self.dim}")
        if msg.get("perturbation") is not None:
            p = msg["perturbation"]
            strength = float(p["strength"])
            mats = [complex_array(m, (self.dim, self.dim)) for m in p["matrices"]]
            if len(mats) != len(self.controls):
                raise DeviceError("one perturbation matrix per control is needed")
        elif self.delta > 0:
            strength, mats = self.draw_perturbation(int(msg["seed"]))
        else:
            strength, mats = 0.0, [np.zeros((self.dim, self.dim))] * len(self.controls)
        if self.drift > 0:
            self.drift_offset = self.drift_offset + self.drift * self.drift_rng.standard_normal(self.n)
        error = self.error_hamiltonian()
        self.hamiltonians = [a * h + strength * m + error
                             for a, h, m in zip(self.amplitude, self.controls, mats)]
        self.episode = {"initial": initial, "steps": [], "cache": {}}
        return {"strength": strength}

    def error_hamiltonian(self):
        """sum_q (detuning_q + drift_q) Z_q + zz sum_q Z_q Z_{q+1}: added to every control."""
        h = np.zeros((self.dim, self.dim), dtype=complex)
        for q in range(self.n):
            h += (self.detuning[q] + self.drift_offset[q]) * z_on(q, self.n)
        if self.zz != 0:
            for q in range(self.n - 1):
                h += self.zz * (z_on(q, self.n) @ z_on(q + 1, self.n))
        return h

    def apply(self, msg):
        if self.episode is None:
            raise DeviceError("`start` an episode first")
        k = int(msg["control"])
        a = float(msg["duration"])
        if not (0 <= k < len(self.controls)):
            raise DeviceError(f"control {k} does not exist (0..{len(self.controls) - 1})")
        if not np.isfinite(a):
            raise DeviceError(f"duration {a} is not finite")
        self.episode["steps"].append((k, a))
        return {}

    # -- the physics of one step, as circuit instructions -------------------------------
    def step_instruction(self, k, a):
        cache = self.episode["cache"]
        key = (k, a)
        if key in cache:
            return cache[key]
        # Evolution under sign(a) H for |a| (the environment's convention).
        h = np.sign(a) * self.hamiltonians[k] if a != 0 else self.hamiltonians[k]
        t = abs(a)
        if not self.open:
            inst = ("unitary", UnitaryGate(scipy.linalg.expm(-1j * t * h), check_input=False))
        elif self.args.split:
            inst = ("split", UnitaryGate(scipy.linalg.expm(-1j * t * h), check_input=False), t)
        else:
            inst = ("channel", SuperOp(self.lindblad_channel(h, t)))
        cache[key] = inst
        return inst

    def lindblad_channel(self, h, t):
        """exp(t L) of d rho/dt = -i[H, rho] + sum_j D[L_j] rho, as a column-stacking
        superoperator (Qiskit's SuperOp convention)."""
        d = self.dim
        eye = np.eye(d)
        # vec(A rho B) = (B^T kron A) vec(rho) for column-stacking vec.
        gen = -1j * (np.kron(eye, h) - np.kron(h.T, eye))
        for j, (g1, gphi) in enumerate(self.rates):
            ops = []
            if g1 > 0:
                ops.append(np.sqrt(g1) * lowering_on(j, self.n))
            if gphi > 0:
                ops.append(np.sqrt(gphi / 2) * z_on(j, self.n))
            for op in ops:
                ld = op.conj().T @ op
                gen += np.kron(op.conj(), op) - 0.5 * (np.kron(eye, ld) + np.kron(ld.T, eye))
        return scipy.linalg.expm(t * gen)

    def prepared(self):
        """The circuit that prepares the initial state and replays the steps so far."""
        qc = QuantumCircuit(self.n, self.n)
        qubits = list(range(self.n))
        # The preparation: Aer's density-matrix method takes the state directly.
        psi = self.episode["initial"]
        qc.append(SetDensityMatrix(np.outer(psi, psi.conj())), qubits)
        for k, a in self.episode["steps"]:
            inst = self.step_instruction(k, a)
            if inst[0] == "unitary":
                qc.append(inst[1], qubits)
            elif inst[0] == "channel":
                qc.append(inst[1], qubits)
            else:
                qc.append(inst[1], qubits)
                for j in range(self.n):
                    # Our qubit j + 1 is Qiskit's qubit n - 1 - j.
                    t1 = self.t1[j] if self.t1[j] is not None else np.inf
                    t2 = self.t2[j] if self.t2[j] is not None else (2 * t1)
                    qc.append(thermal_relaxation_error(t1, t2, inst[2]).to_instruction(),
                              [self.n - 1 - j])
        return qc

    def density(self):
        """The exact density matrix after the steps so far (kept until the next step)."""
        key = len(self.episode["steps"])
        if self.episode.get("rho_at") != key:
            qc = self.prepared()
            qc.save_density_matrix()
            result = self.sim_exact.run(qc).result()
            self.episode["rho"] = np.asarray(result.data(0)["density_matrix"])
            self.episode["rho_at"] = key
        return self.episode["rho"]

    # -- measurement --------------------------------------------------------------------
    def measure(self, msg):
        if self.episode is None:
            raise DeviceError("`start` an episode first")
        labels = msg["observables"]
        for label in labels:
            if len(label) != self.n or any(c not in "IXYZ" for c in label):
                raise DeviceError(f"`{label}` is not a Pauli label on {self.n} qubits")
        shots = msg.get("shots")
        if shots is None:
            rho = self.density()
            values = []
            for label in labels:
                weight = sum(c != "I" for c in label)
                v = np.real(np.trace(rho @ pauli_matrix(label)))
                values.append(float(v * (1 - 2 * self.readout) ** weight))
            return {"values": values, "exact": True, "shots": 0, "circuits": 0}
        shots = int(shots)
        if shots < 1:
            raise DeviceError("shots must be >= 1")
        base = self.prepared()
        circuits = []
        for label in labels:
            qc = base.copy()
            measured = []
            for j, c in enumerate(label):
                q = self.n - 1 - j
                if c == "X":
                    qc.h(q)
                elif c == "Y":
                    qc.sdg(q)
                    qc.h(q)
                if c != "I":
                    measured.append(q)
            for q in measured:
                qc.measure(q, q)
            circuits.append((qc, measured))
        runnable = [c for c, m in circuits if m]
        counts = self.sim.run(
            runnable, shots=shots, seed_simulator=int(self.shot_rng.integers(2**31))
        ).result().get_counts() if runnable else []
        if len(runnable) == 1:
            counts = [counts]
        values = []
        it = iter(counts)
        for qc, measured in circuits:
            if not measured:
                values.append(1.0)
                continue
            total = 0
            for bits, c in next(it).items():
                # Qiskit's bit string: clbit 0 is the rightmost character.
                bits = bits.replace(" ", "")
                parity = sum(bits[len(bits) - 1 - q] == "1" for q in measured) % 2
                total += c * (-1 if parity else 1)
            values.append(total / shots)
        return {
            "values": values,
            "exact": False,
            "shots": shots * len(runnable),
            "circuits": len(runnable),
        }

    def privileged(self, msg):
        if self.args.no_privileged:
            raise DeviceError("this device does not report privileged metrics")
        if self.episode is None:
            raise DeviceError("`start` an episode first")
        rho = self.density()
        out = {"purity": float(np.real(np.trace(rho @ rho))) if self.open else None}
        if msg.get("target") is not None:
            t = complex_array(msg["target"])
            out["fidelity"] = float(np.real(np.conj(t) @ rho @ t))
        if self.cost is not None:
            out["energy"] = float(np.real(np.trace(rho @ self.cost)))
        return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--t1", help="T1, one value or one per qubit (comma-separated); off by default")
    parser.add_argument("--t2", help="T2, one value or one per qubit; with --t1 alone, 2 T1")
    parser.add_argument("--readout", type=float, default=0.0, help="symmetric readout flip probability")
    parser.add_argument("--seed", type=int, default=0, help="seed of the hidden perturbations and of the shots")
    parser.add_argument("--delta", type=float, help="hidden perturbation strength (default: the problem's)")
    parser.add_argument("--detuning",
                        help="model mismatch: a static detuning delta_q Z_q added to every control, "
                             "one value or one per qubit (comma-separated); off by default")
    parser.add_argument("--amplitude",
                        help="model mismatch: control k runs as a_k H_k, one factor or one per "
                             "control (e.g. 0.97 for a 3%% under-rotation); 1 by default")
    parser.add_argument("--zz", type=float, default=0.0,
                        help="model mismatch: a residual coupling zz Z_q Z_{q+1} between neighbours")
    parser.add_argument("--drift", type=float, default=0.0,
                        help="model mismatch: each qubit's detuning takes a Gaussian random-walk "
                             "step of this size at every episode started")
    parser.add_argument("--split", action="store_true",
                        help="thermal relaxation after each unitary instead of the exact Lindblad channel")
    parser.add_argument("--no-privileged", action="store_true",
                        help="behave like hardware: report no fidelity, energy or purity")
    args = parser.parse_args()
    device = Device(args)
    handlers = {
        "hello": device.hello,
        "start": device.start,
        "apply": device.apply,
        "measure": device.measure,
        "privileged": device.privileged,
    }
    exit_after = os.environ.get("AER_DEVICE_EXIT_AFTER")
    exit_after = int(exit_after) if exit_after else None
    served = 0
    for line in sys.stdin:
        line = line.strip()
        if not line:
            continue
        if exit_after is not None and served >= exit_after:
            print(f"fault injection: exiting after {served} requests", file=sys.stderr, flush=True)
            sys.exit(17)
        served += 1
        try:
            msg = json.loads(line)
            op = msg.get("op")
            if op == "bye":
                print(json.dumps({"ok": True}), flush=True)
                return
            if op not in handlers:
                raise DeviceError(f"unknown op `{op}`")
            reply = handlers[op](msg)
            reply["ok"] = True
        except DeviceError as e:
            reply = {"ok": False, "error": str(e)}
        except (KeyError, TypeError, ValueError) as e:
            reply = {"ok": False, "error": f"malformed request: {e!r}"}
        except Exception as e:  # noqa: BLE001 - the environment gets every failure as a message
            reply = {"ok": False, "error": f"{type(e).__name__}: {e}"}
        print(json.dumps(reply), flush=True)


if __name__ == "__main__":
    main()
