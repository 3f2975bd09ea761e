#!/usr/bin/env bash
# Reruns docs/results.md "Sim to real": trains the four policies of docs/data/sim_to_real
# (a run directory that has finished is kept), predicts each in process with the device's
# noise model, runs each on the Qiskit Aer reference device, and replays robust GRAPE's
# recorded sequences on the device. Writes sim_*.json, dev_*.json and rg_dev_*.jsonl into
# OUT (default runs/sim_to_real). Needs `pip install -r devices/qiskit_aer/requirements.txt`
# and `cargo build -p qrl-experiments --bin qrl`.
set -euo pipefail
cd "$(dirname "$0")/../.."
out=${1:-runs/sim_to_real}
qrl=${QRL:-target/debug/qrl}
records=docs/data/sim_to_real
device="python3 devices/qiskit_aer/device.py --t1 100 --t2 50 --readout 0.02 --seed 11"
noise=(--set env.shots=1000 --set env.readout_error=0.02 --set env.t1=100 --set env.t2=50)
mkdir -p "$out"
for task in 1q 2q; do
  on_device=$([ "$task" = 1q ] && echo 100 || echo 30)
  for kind in exact noisy; do
    run="$out/s2r_${task}_${kind}-s1"
    if [ ! -f "$run/summary.json" ]; then
      "$qrl" train --config "$records/s2r_${task}_${kind}-s1/config.toml" --run-dir "$run" --quiet
    fi
    "$qrl" eval "$run" "${noise[@]}" --set eval.trajectories=100 \
      --output "$out/sim_${task}_${kind}.json"
    "$qrl" eval "$run" --device "$device" --set env.shots=1000 --set device.processes=2 \
      --set eval.trajectories="$on_device" --output "$out/dev_${task}_${kind}.json"
  done
done
python3 docs/scripts/device_rollouts.py "$records/rg_1q.json" "$out/rg_dev_1q.jsonl" \
  --qrl "$qrl" --preset single_qubit_quick --set env.shots=1000 --device "$device" --count 40
python3 docs/scripts/device_rollouts.py "$records/rg_2q.json" "$out/rg_dev_2q.jsonl" \
  --qrl "$qrl" --preset two_qubit_quick --set env.delta=0.05 --set env.shots=1000 \
  --device "$device" --count 15
