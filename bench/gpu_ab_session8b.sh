#!/usr/bin/env bash
# Session 8's second GPU call (bench/results_gpu_2026-12-21_s8/README.txt): run from a folder holding gpu_head.tgz
# (git archive HEAD), after .gpu/2/install.sh.  numerics.fast_math on CUDA: its tests, the forward rate and the scan
# with and without it, interleaved; the cold start of the API.  Everything to stdout.
mkdir -p /tmp/B; tar xzf gpu_head.tgz -C /tmp/B
cd /tmp/B
r() { local lim=$1; shift; echo "== $* ($(date +%T))"; PYTHONPATH=/tmp/B:/tmp/site timeout $lim "$@" 2>&1; }
nvidia-smi --query-gpu=name,memory.total,clocks.max.sm --format=csv,noheader
r 200 python3 -m pytest -q -p no:cacheprovider --device cuda:0 -k cuda tests/kernels/test_sweep_fast_math.py \
  tests/kernels/test_metrics_observation.py tests/kernels/test_sweep_builds.py --tb=short | tail -15
for fm in 0 1 0 1; do r 40 python3 bench/throughput_ab.py cuda float32 32 262144 1.0 $fm | tail -1; done
for f in "" --fast-math "" --fast-math; do
  r 40 python3 bench/scan_throughput.py --device cuda --batch 65536 --periods 3 $f | tail -1 | cut -c1-330; done
r 40 python3 bench/throughput_ab.py cuda float64 32 262144 1.0 0 | tail -1
r 150 python3 bench/cold_start.py --device cuda --out /tmp/cs --what api | tail -6
echo "== done $(date +%T)"
