#!/usr/bin/env bash
# Session 8's GPU call (bench/RESULTS.md session 8): run from a folder holding gpu_prev.tgz (git archive c5103f4, the
# tree before the metrics observation) and gpu_head.tgz (git archive HEAD), after .gpu/2/install.sh.  Everything goes
# to stdout (the call's output), each script under its own timeout.
mkdir -p /tmp/A /tmp/B; tar xzf gpu_prev.tgz -C /tmp/A; tar xzf gpu_head.tgz -C /tmp/B
cd /tmp/B
r() { local t=$1 lim=$2; shift 2; echo "== $* [$t] ($(date +%T))"; PYTHONPATH=/tmp/$t:/tmp/site timeout $lim "$@" 2>&1; }
nvidia-smi --query-gpu=name,memory.total,clocks.max.sm --format=csv,noheader
r A 70 python3 bench/scan_throughput.py --device cuda --batch 65536 --periods 3 | tail -1 | cut -c1-400
r B 70 python3 bench/scan_throughput.py --device cuda --batch 65536 --periods 3 | tail -1 | cut -c1-400
r A 40 python3 bench/scan_throughput.py --device cuda --batch 65536 --periods 3 | tail -1 | cut -c1-400
r B 40 python3 bench/scan_throughput.py --device cuda --batch 65536 --periods 3 | tail -1 | cut -c1-400
r B 90 python3 bench/kernel_profile.py --device cuda --batches 1,65536 --nodes 32 --precision float32 --reps 5 \
  | grep -E "^B =|launches|wall|wing_|observe|accumulate|thorax" | cut -c1-170
r B 150 python3 -m pytest -q -p no:cacheprovider --device cuda:0 -k cuda tests/kernels/test_metrics_observation.py \
  tests/kernels/test_sweep_builds.py | tail -3
r B 160 python3 bench/register_probe.py --batch 262144 --variants default,r64,r96,r128,lb128,fast,r96+fast \
  | grep -v "^{"
r B 80 python3 bench/passive_throughput.py --device cuda --out /tmp/pt --batches 65536 --precisions float32 \
  --layouts imposed,6 | tail -4 | cut -c1-300
echo "== done $(date +%T)"
