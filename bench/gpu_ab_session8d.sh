#!/usr/bin/env bash
# Session 8's last GPU call: from a folder holding gpu_prev.tgz (git archive c5103f4) and gpu_head.tgz (git archive
# HEAD), after .gpu/2/install.sh.  The scan path after the fused sums step, A/B interleaved (each tree with its own
# script); the CUDA tests of the metrics path.
mkdir -p /tmp/A /tmp/B; tar xzf gpu_prev.tgz -C /tmp/A; tar xzf gpu_head.tgz -C /tmp/B
cd /tmp/B
nvidia-smi --query-gpu=name,memory.total,clocks.max.sm --format=csv,noheader
for t in A B A B; do echo "== scan $t ($(date +%T))"; PYTHONPATH=/tmp/$t:/tmp/site timeout 60 python3 \
  /tmp/$t/bench/scan_throughput.py --device cuda --batch 65536 --periods 3 2>&1 | tail -1 | cut -c1-300; done
echo "== scan B 262144"; PYTHONPATH=/tmp/B:/tmp/site timeout 60 python3 bench/scan_throughput.py --device cuda \
  --batch 262144 --periods 3 2>&1 | tail -1 | cut -c1-300
for f in "" --fast-math; do echo "== passive $f"; PYTHONPATH=/tmp/B:/tmp/site timeout 80 python3 bench/passive_throughput.py \
  --device cuda --out /tmp/pt --batches 65536 --precisions float32 --layouts 6 $f 2>&1 | grep moth_steps | cut -c1-200; done
for f in 0 1; do PYTHONPATH=/tmp/B:/tmp/site timeout 40 python3 bench/throughput_ab.py cuda float32 32 262144 1.0 $f \
  2>&1 | tail -1; done
echo "== cuda tests"; PYTHONPATH=/tmp/B:/tmp/site timeout 150 python3 -m pytest -q -p no:cacheprovider \
  --device cuda:0 -k cuda tests/kernels/test_metrics_observation.py tests/kernels/test_sweep_fast_math.py \
  tests/kernels/test_sweep_builds.py tests/core/test_devices.py tests/core/test_run_metrics_graphs.py --tb=short 2>&1 | tail -12
echo "== done $(date +%T)"
