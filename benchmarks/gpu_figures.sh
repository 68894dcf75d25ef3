#!/usr/bin/env bash
# Reproduce the GPU figures of the docs (study.md, performance.md, algorithms.md, the task
# pages), resumably and within a time budget. Each job writes to $RESULTS/<job>; a finished
# job leaves $RESULTS/<job>/.done and is skipped on the next call, an interrupted study
# resumes from its finished cells.
#
#   pip install -e ".[warp,evosax]"
#   bash benchmarks/gpu_figures.sh [SECONDS] [JOB ...]
#
# SECONDS (default 3600) bounds the whole call; jobs that do not fit are left for the next
# one. JOB names select jobs (default: all, in the order below). RISKDR overrides the CLI
# (default: riskdr), RESULTS the output root (default: results/gpu); BACKEND=mjx runs every
# job on that backend instead (no MuJoCo Warp needed; the bench jobs then time it alone).
#
# Jobs, in order:
#   paper          riskdr study --preset paper (timed alone: performance.md's grid time)
#   r0             the paper preset's R = 0 cell alone (20 seeds)
#   bench_pusht    warp fused vs unfused (MuJoCo Warp's kernels) and mjx on pusht, R 16/64
#   per_step       the paper preset with planner.risk_mode = per_step at R in {0, 16, 64}
#   s60            the paper preset with 60 seeds at R in {0, 16, 64}, one cell per call
#   spc            examples/spc_comparison_study.toml with paired CIs against PS (its
#                  predictive-sampling cells are reused from the paper job's, if there)
#   pivot          riskdr study --preset pivot
#   cube_rotate    riskdr study --preset cube_rotate
#   bench_tasks    warp fused vs unfused and mjx on pivot and cube_rotate
# and, named only (not in the default list), the studies beyond the paper at SEEDS seeds
# (default 10):
#   robustness     riskdr study --preset robustness
#   budget         riskdr study --preset budget at K·R = 2048
#   spectrum       riskdr study --preset risk-spectrum at R in {0, 16}
#   pivot_robustness  the robustness preset on pivot (its pair frictions scaled)
#   pivot_spectrum    the risk-spectrum preset on pivot at R in {0, 16}
#   crossover      benchmarks/nv_family.py's models (nv 5..15): warp with and without the
#                  fused position, velocity, tail and contact stages at R 16, one process;
#                  $RESULTS/crossover/summary.md names the crossover (AUTO_FUSED_MAX_NV);
#                  CROSSOVER_NV="7 9" benches those members only
#   bench_contact  warp with and without the fused contact rows (warp.fused_contact), side
#                  by side per task, on pusht (R 1/16/64), pivot and cube_rotate (R 16/64),
#                  one process per task and setting, one file per task (CONTACT_TASKS
#                  overrides the task list)
#   lanes          benchmarks/solver_lanes.sh: the fused solver with 1, 8 and 32 threads per
#                  world (fused_solver_lanes): states against one lane (pusht, pivot),
#                  latency at K = 128, riskdr bench with 1 and auto lanes, throughput
#   profile_latency  benchmarks/warp_profile.py at K = 128 and R 1/16/64: the per-kernel GPU
#                  time of one planner rollout where the replan is latency-bound
# Study jobs after `bench_pusht` run two at a time (PAIR=0 runs them one by one; the timing
# jobs, paper, bench_*, crossover and profile_latency, always run alone): their wall
# times are then not comparable with a job run alone. A pair's JAX processes get 30 % of the
# GPU each (XLA_PYTHON_CLIENT_MEM_FRACTION=0.3): MuJoCo Warp allocates outside JAX's pool,
# and two processes at 45 % left it too little for `pivot`'s R = 64 call (an H200).
#
# On a GPU machine without a package index: WHEELS="DIR_OR_WHEEL ..." installs those wheels
# (riskdr's dependencies that the machine lacks) and this checkout with pip --no-index
# --no-deps into SITE (default /tmp/riskdr-site), puts SITE on PYTHONPATH and runs the CLI as
# `$PYTHON -m riskdr_core.cli.main` (PYTHON: default python3); BACKEND then defaults to mjx
# if MuJoCo Warp is not there.
# A riskdr wheel among WHEELS (`pip wheel --no-deps . -w DIR`) is installed instead of
# building the checkout there (which needs setuptools >= 77). The install counts against
# SECONDS.
#
# ARCHIVE=FILE.tgz writes all of $RESULTS into one archive after every job (for machines
# that hand back single files: results folders are several levels deep). Keep RESULTS on a
# disk that outlives the call there, so that the next call resumes from it.
set -u
budget=${1:-3600}
shift || true
t0=$(date +%s)
RESULTS=${RESULTS:-results/gpu}
here=$(cd "$(dirname "$0")" && pwd)  # benchmarks/, for its scripts
PAIR=${PAIR:-1}
SEEDS=${SEEDS:-10}
BACKEND=${BACKEND:-}
PYTHON=${PYTHON:-python3}
if [ -n "${WHEELS:-}" ]; then
  SITE=${SITE:-/tmp/riskdr-site}
  whl=()
  for w in $WHEELS; do
    if [ -d "$w" ]; then whl+=("$w"/*.whl); else whl+=("$w"); fi
  done
  case " ${whl[*]}" in */riskdr-[0-9]*.whl*) ;; *) whl+=(.) ;; esac
  "$PYTHON" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --no-build-isolation --target "$SITE" "${whl[@]}" || { echo "== install failed" >&2; exit 3; }
  export PYTHONPATH=$SITE${PYTHONPATH:+:$PYTHONPATH}
  RISKDR=${RISKDR:-$PYTHON -m riskdr_core.cli.main}
  if [ -z "$BACKEND" ] && ! "$PYTHON" -c "import mujoco_warp" 2>/dev/null; then BACKEND=mjx; fi
fi
RISKDR=${RISKDR:-riskdr}
"$PYTHON" -c "import jax, mujoco; print('== jax', jax.__version__, jax.devices(), 'mujoco', mujoco.__version__)" 2>&1 | tail -1
mkdir -p "$RESULTS"
left() { echo $(( budget - ($(date +%s) - t0) )); }
unfused="--option warp.fused_tail=false --option warp.fused_velocity=false --option warp.fused_position=false"

job_cmd() {
  local out="$RESULTS/$1" set="" b1="--backend warp --backend mjx" b2="--backend warp"
  if [ -n "$BACKEND" ]; then
    set="--set backend.name=$BACKEND" b1="--backend $BACKEND" b2=""
  fi
  local r3="--set 'study.grid={\"episode.domains\": [0, 16, 64], \"risk.name\": [\"mean\", \"max\", \"min\"]}' --set 'study.figure_domains=[0, 16, 64]'"
  local pivot="--set task.name=pivot --set algorithm.config.sigma=0.3 --set episode.seconds=3.0"
  case $1 in
    paper) echo "$RISKDR study --preset paper --out $out --no-progress $set" ;;
    r0) echo "$RISKDR study --preset paper --out $out --no-progress $set --set 'study.grid={\"episode.domains\": [0], \"risk.name\": [\"mean\"]}' --set 'study.figure_domains=[0]'" ;;
    per_step) echo "$RISKDR study --preset paper --out $out --no-progress $set --set planner.risk_mode=per_step $r3" ;;
    # one cell per call: the three R = 64 cells of 60 seeds as one call took over 560 s on an
    # H200 and a cell is committed only when its call ends (not a study's identity: resumes)
    s60) echo "$RISKDR study --preset paper --out $out --no-progress $set --set study.seeds=60 --set study.cells_per_call=1 $r3" ;;
    spc) local reuse=""  # predictive sampling's cells are the paper job's
      [ -d "$RESULTS/paper/cells" ] && reuse="--reuse $RESULTS/paper"
      echo "$RISKDR study examples/spc_comparison_study.toml --out $out --no-progress $set $reuse --set 'study.reference={\"algorithm.name\": \"predictive_sampling\"}'" ;;
    pivot|cube_rotate) echo "$RISKDR study --preset $1 --out $out --no-progress $set" ;;
    robustness) echo "$RISKDR study --preset robustness --out $out --no-progress $set --set study.seeds=$SEEDS" ;;
    budget) echo "$RISKDR study --preset budget --out $out --no-progress $set --set study.seeds=$SEEDS --set 'study.budget.rollouts=[2048]'" ;;
    pivot_robustness) echo "$RISKDR study --preset robustness --out $out --no-progress $set --set study.seeds=$SEEDS $pivot --set mismatch.friction.field=pair_friction --set mismatch.friction.rows=null --set 'mismatch.friction.cols=[0, 1]' --set 'mismatch.mass.rows=[\"box\"]'" ;;
    pivot_spectrum) echo "$RISKDR study --preset risk-spectrum --out $out --no-progress $set --set study.seeds=$SEEDS $pivot --set 'study.grid.episode.domains=[0, 16]' --set 'study.figure_domains=[0, 16]'" ;;
    spectrum) echo "$RISKDR study --preset risk-spectrum --out $out --no-progress $set --set study.seeds=$SEEDS --set 'study.grid.episode.domains=[0, 16]' --set 'study.figure_domains=[0, 16]'" ;;
    crossover)
      local on="" off="" k
      for k in fused_position fused_velocity fused_tail fused_contact; do
        on="$on --option warp.$k=true"; off="$off --option warp.$k=false"; done
      # one file per model, kept: a call cut short resumes at the first model not done
      echo "runs=\$($PYTHON $here/nv_family.py $out/models ${CROSSOVER_NV:+--nv $CROSSOVER_NV}) && for f in \$runs; do n=\$(basename \$(dirname \$f)); [ -s $out/\$n.jsonl ] && continue; for o in '$on' '$off'; do $RISKDR bench --config \$f --backend warp -R 16 --json --in-process \$o; done > $out/\$n.part && mv $out/\$n.part $out/\$n.jsonl; done; cat $out/nv*.jsonl > $out/bench.jsonl; $PYTHON $here/nv_family.py --summarize $out/bench.jsonl > $out/summary.md; cat $out/summary.md" ;;
    bench_contact)  # one file per task, kept: a call cut short resumes at the next task
      echo "for t in ${CONTACT_TASKS:-pusht pivot cube_rotate}; do [ -s $out/task_\$t.jsonl ] && continue; r='-R 16 -R 64'; [ \$t = pusht ] && r='-R 1 -R 16 -R 64'; for c in true false; do $RISKDR bench --task \$t --backend warp \$r --json --in-process --option warp.fused_contact=\$c; done > $out/task_\$t.part && mv $out/task_\$t.part $out/task_\$t.jsonl; done; cat $out/task_*.jsonl > $out/bench.jsonl" ;;
    lanes) echo "PYTHON='$PYTHON' RISKDR='$RISKDR' bash $here/solver_lanes.sh $out" ;;
    profile_latency)  # per-kernel GPU time of one planner rollout at K = 128, per R
      echo "for r in 1 16 64; do [ -s $out/R\$r.json ] && continue; $PYTHON $here/warp_profile.py -K 128 -R \$r --repeats 10 --top 16 > $out/R\$r.part && mv $out/R\$r.part $out/R\$r.json; done; cat $out/R*.json" ;;
    bench_pusht|bench_tasks)
      local tasks=pusht unf=":"
      [ "$1" = bench_tasks ] && tasks="pivot cube_rotate"
      [ -n "$b2" ] && unf="$RISKDR bench --task \$t $b2 -R 16 -R 64 --json $unfused"
      echo "for t in $tasks; do $RISKDR bench --task \$t $b1 -R 16 -R 64 --json; $unf; done > $out/bench.jsonl" ;;
    *) echo "unknown job $1 (see the header of $0)" >&2; return 2 ;;
  esac
}

run_job() {  # run_job NAME SECONDS
  local name=$1 limit=$2 out="$RESULTS/$1" cmd rc start
  [ -f "$out/.done" ] && { echo "== $name: done before"; return 0; }
  cmd=$(job_cmd "$name") || return 2
  mkdir -p "$out"
  echo "== $name: start, ${limit}s left: $cmd"
  start=$(date +%s)
  timeout --signal=TERM --kill-after=30 "$limit" bash -c "$cmd" > "$out/log.txt" 2>&1
  rc=$?
  echo "$name rc=$rc wall=$(( $(date +%s) - start ))s" >> "$out/log.txt"
  [ $rc -eq 0 ] && touch "$out/.done"
  echo "== $name: rc=$rc after $(( $(date +%s) - start ))s"; tail -3 "$out/log.txt"
}

archive() {  # all of $RESULTS into $ARCHIVE (atomically), if set
  [ -n "${ARCHIVE:-}" ] || return 0
  tar czf "$ARCHIVE.part" -C "$(dirname "$RESULTS")" "$(basename "$RESULTS")" \
    && mv "$ARCHIVE.part" "$ARCHIVE" || echo "== archive failed" >&2
}

timed() {  # the jobs whose wall or kernel times are the figure: never run beside another
  case $1 in paper|bench*|crossover|profile*) return 0 ;; esac; return 1
}

jobs=("$@")
[ ${#jobs[@]} -eq 0 ] && jobs=(paper bench_pusht per_step s60 spc pivot cube_rotate bench_tasks)
i=0
while [ $i -lt ${#jobs[@]} ]; do
  l=$(left)
  [ "$l" -lt 60 ] && { echo "== out of time: ${jobs[*]:$i} left"; break; }
  a=${jobs[$i]}
  b=${jobs[$((i + 1))]:-}
  if [ "$PAIR" = 1 ] && [ -n "$b" ] && ! timed "$a" && ! timed "$b"; then
    XLA_PYTHON_CLIENT_MEM_FRACTION=0.3 run_job "$a" "$l" &
    XLA_PYTHON_CLIENT_MEM_FRACTION=0.3 run_job "$b" "$l"
    wait
    i=$((i + 2))
  else
    run_job "$a" "$l"
    i=$((i + 1))
  fi
  archive
done
archive
echo "== total $(( $(date +%s) - t0 ))s"
