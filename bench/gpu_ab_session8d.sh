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
echo "== cuda tests"; PYTHONPATH=/tmp/B:/tmp/site timeout 150 python3 -m pytest -q -p no:cacheprovider \
  --device cuda:0 -k cuda tests/kernels/test_metrics_observation.py tests/kernels/test_sweep_fast_math.py \
  tests/kernels/test_sweep_builds.py tests/core/test_devices.py tests/core/test_run_metrics_graphs.py --tb=short 2>&1 | tail -6
echo "== done $(date +%T)"
