#!/usr/bin/env bash
# Session 7's last GPU call (bench/results_gpu_2026-12-21_s7/ab/README.txt): run from a folder holding gpu_prev.tgz
# (git archive --format=tar.gz 27612d4) and gpu_head.tgz (git archive --format=tar.gz HEAD), after .gpu/2/install.sh.
out=$1; mkdir -p $out /tmp/A /tmp/B; tar xzf gpu_prev.tgz -C /tmp/A; tar xzf gpu_head.tgz -C /tmp/B
cd /tmp/B
for t in A B; do
  echo "== throughput $t"; PYTHONPATH=/tmp/$t:/tmp/site timeout 50 python3 /tmp/B/bench/throughput_ab.py cuda float32 32 262144 2>&1 | tail -1
done
echo "== kernel_profile B"; PYTHONPATH=/tmp/B:/tmp/site timeout 60 python3 /tmp/B/bench/kernel_profile.py --device cuda --batches 65536 --nodes 32 --precision float32 --reps 5 2>&1 | grep -E "launches|wall|wing_" | cut -c1-160
echo "== throughput A again"; PYTHONPATH=/tmp/A:/tmp/site timeout 30 python3 /tmp/B/bench/throughput_ab.py cuda float32 32 262144 2>&1 | tail -1
echo "== throughput B again"; PYTHONPATH=/tmp/B:/tmp/site timeout 30 python3 /tmp/B/bench/throughput_ab.py cuda float32 32 262144 2>&1 | tail -1
echo "== scan B"; PYTHONPATH=/tmp/B:/tmp/site timeout 40 python3 /tmp/B/bench/scan_throughput.py --device cuda --batch 65536 --periods 3 2>&1 | tail -1 | cut -c150-330
echo "== cuda test"; PYTHONPATH=/tmp/B:/tmp/site timeout 60 python3 -m pytest -q -p no:cacheprovider --device cuda:0 -k cuda tests/kernels/test_sweep_builds.py 2>&1 | tail -1
echo "== done $(date +%T)"
