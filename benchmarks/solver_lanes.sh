#!/usr/bin/env bash
# The fused solver with several threads per world (warp.fused_solver_lanes), on one GPU:
#
#   bash benchmarks/solver_lanes.sh OUT_DIR
#
# writes, one file per part (a part already written is skipped: a call cut short resumes)
#   compare.jsonl          states with 32 lanes against one lane per world (pusht, pivot,
#                          R = 16): benchmarks/warp_profile.py --compare-lanes
#   latency_R{1,16,64}.jsonl  K = 128: one planner rollout's graph replay and kernel GPU
#                          times with 1, 8 and 32 lanes
#   bench_{pusht,pivot}.jsonl riskdr bench -R 1 -R 16 -R 64 with 1 and "auto" lanes
#   throughput_K*_R*.jsonl 16,384 to 122,880 worlds with 1 and 32 lanes
# PYTHON (default python3) runs the scripts, RISKDR (default riskdr) the CLI.
set -u
out=${1:?usage: $0 OUT_DIR}
here=$(cd "$(dirname "$0")" && pwd)
PYTHON=${PYTHON:-python3}
RISKDR=${RISKDR:-riskdr}
profile="$PYTHON $here/warp_profile.py"
mkdir -p "$out"

part() {  # part FILE COMMAND...: COMMAND's stdout into $out/FILE unless already there
  local file=$1
  shift
  [ -s "$out/$file" ] && return 0
  "$@" > "$out/$file.part" && mv "$out/$file.part" "$out/$file"
}

compare() {
  for t in pusht pivot; do $profile --task $t -R 16 --compare-lanes --solver-lanes 32 || return; done
}

bench() {
  for n in 1 auto; do
    $RISKDR bench --task "$1" --backend warp -R 1 -R 16 -R 64 --json --in-process \
      --option warp.fused_solver_lanes=$n || return
  done
}

part compare.jsonl compare || exit
for r in 1 16 64; do
  part latency_R$r.jsonl $profile -K 128 -R $r --repeats 10 --top 8 --solver-lanes 1,8,32 || exit
done
for t in pusht pivot; do part bench_$t.jsonl bench $t || exit; done
for kr in "128 128" "512 64" "1920 64"; do
  set -- $kr
  part throughput_K$1_R$2.jsonl $profile -K $1 -R $2 --repeats 3 --top 8 --solver-lanes 1,32 \
    || exit
done
