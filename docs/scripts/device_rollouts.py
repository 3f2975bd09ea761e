#!/usr/bin/env python3
"""Replays a baseline record's best sequence on a device, one `qrl rollout --device` per
episode seed, and writes one rollout (JSON) per line; prints the mean fidelity with its
standard error.

    python3 docs/scripts/device_rollouts.py RECORD.json OUT.jsonl --preset P [--set K=V ...]
        --device "python3 devices/qiskit_aer/device.py ..." [--first 9001] [--count 40]
        [--qrl target/debug/qrl]
"""

import argparse
import json
import statistics
import subprocess
import sys


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("record")
    ap.add_argument("out")
    ap.add_argument("--preset", required=True)
    ap.add_argument("--set", action="append", default=[], dest="sets")
    ap.add_argument("--device", required=True)
    ap.add_argument("--first", type=int, default=9001)
    ap.add_argument("--count", type=int, default=40)
    ap.add_argument("--qrl", default="target/debug/qrl")
    a = ap.parse_args()
    controls = json.load(open(a.record))["controls_of_best"]
    actions = ",".join(repr(float(x)) for x in controls)
    fidelities = []
    with open(a.out, "w") as out:
        for seed in range(a.first, a.first + a.count):
            cmd = [a.qrl, "rollout", "--preset", a.preset, "--actions", actions,
                   "--seed", str(seed), "--device", a.device]
            for s in a.sets:
                cmd += ["--set", s]
            done = subprocess.run(cmd, capture_output=True, text=True, check=True)
            line = done.stdout.strip()
            out.write(line + "\n")
            fidelities.append(json.loads(line)["final"]["fidelity"])
            print(f"seed {seed}: {fidelities[-1]:.6f}", file=sys.stderr, flush=True)
    n = len(fidelities)
    sd = statistics.stdev(fidelities) if n > 1 else 0.0
    print(json.dumps({"n": n, "mean": statistics.fmean(fidelities), "std": sd,
                      "se": sd / n ** 0.5}))


if __name__ == "__main__":
    main()
