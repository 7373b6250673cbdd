#!/usr/bin/env bash
# Session 8's third GPU call (bench/results_gpu_2026-12-21_s8/README.txt): from a folder holding gpu_prev.tgz
# (git archive c5103f4) and gpu_head.tgz (git archive HEAD), after .gpu/2/install.sh.  The scan path after the
# kinematic-thorax step, A/B interleaved; kernel profiles of the tethered and the free step; the CUDA tests.
mkdir -p /tmp/A /tmp/B; tar xzf gpu_prev.tgz -C /tmp/A; tar xzf gpu_head.tgz -C /tmp/B
cd /tmp/B
r() { local t=$1 lim=$2; shift 2; echo "== $* [$t] ($(date +%T))"; PYTHONPATH=/tmp/$t:/tmp/site timeout $lim "$@" 2>&1; }
nvidia-smi --query-gpu=name,memory.total,clocks.max.sm --format=csv,noheader
for t in A B A B; do r $t 60 python3 bench/scan_throughput.py --device cuda --batch 65536 --periods 3 | tail -1 \
  | cut -c1-330; done
r B 40 python3 bench/scan_throughput.py --device cuda --batch 65536 --periods 3 --fast-math | tail -1 | cut -c1-330
r B 40 python3 bench/scan_throughput.py --device cuda --batch 262144 --periods 3 | tail -1 | cut -c1-330
r B 90 python3 bench/kernel_profile.py --device cuda --batches 1,65536 --nodes 32 --precision float32 --reps 5 \
  | grep -E "^B =|launches|wall" | cut -c1-200
r B 90 python3 bench/kernel_profile.py --device cuda --batches 1,65536 --nodes 32 --precision float32 --reps 5 \
  --mode free | grep -E "^B =|launches|wall" | cut -c1-200
r B 150 python3 -m pytest -q -p no:cacheprovider --device cuda:0 -k cuda tests/kernels/test_sweep_fast_math.py \
  tests/kernels/test_metrics_observation.py --tb=short | tail -8
echo "== done $(date +%T)"
