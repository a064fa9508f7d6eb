#!/usr/bin/env bash
# The one prepared GPU run (H100/H200 class): the `paper` scale of one task, stopped at a time budget,
# then the performance table with paper-sized settings on the GPU. Results go to the folder given.
#
#   bash benchmarks/gpu_run.sh OUT_DIR
#
# Environment knobs (defaults in brackets): GPU_RUN_TASK [drawer-open], GPU_RUN_SCALE [paper],
# GPU_RUN_BUDGET_S [480: seconds for the study; the table runs after it], GPU_RUN_PERF [gpu|cpu|none].
# On a CPU, `GPU_RUN_SCALE=tiny GPU_RUN_PERF=none bash benchmarks/gpu_run.sh /tmp/x` checks the script.
set -uo pipefail
out=${1:?usage: benchmarks/gpu_run.sh OUT_DIR}
cd "$(dirname "$0")/.."
mkdir -p "$out"
out=$(cd "$out" && pwd)
task=${GPU_RUN_TASK:-drawer-open}
scale=${GPU_RUN_SCALE:-paper}
budget=${GPU_RUN_BUDGET_S:-480}
perf=${GPU_RUN_PERF:-gpu}
py=.venv/bin/python
[ -x "$py" ] || bash scripts/setup_env.sh
export MUJOCO_GL=egl HF_HUB_OFFLINE=1

{
  echo "date: $(date -u +%FT%TZ)"
  echo "git: $(git rev-parse HEAD 2>/dev/null || echo unknown)"
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null || echo "no nvidia-smi"
  "$py" -c 'import torch; print("torch", torch.__version__, "cuda", torch.cuda.is_available(),
            torch.cuda.get_device_name(0) if torch.cuda.is_available() else "")'
} > "$out/machine.txt" 2>&1
cat "$out/machine.txt"

# The study resumes from its cache, so a second call with a larger budget continues where this stopped.
timeout --signal=INT "$budget" "$py" scripts/benchmark.py --tasks "$task" --scale "$scale" --out "$out/study" \
  > "$out/study.log" 2>&1
study_rc=$?
echo "study exit code: $study_rc (124 = stopped at the ${budget}s budget)" | tee -a "$out/machine.txt"

case "$perf" in
  gpu) "$py" scripts/benchmark.py --perf --perf-gpu > "$out/perf.md" 2>"$out/perf.log" ;;
  cpu) "$py" scripts/benchmark.py --perf > "$out/perf.md" 2>"$out/perf.log" ;;
  none) echo "performance table skipped (GPU_RUN_PERF=none)" > "$out/perf.md" ;;
esac
cat "$out/perf.md"
# A partial study (budget reached) is still a result: its finished stages are in study/.
[ "$study_rc" -eq 0 ] || [ "$study_rc" -eq 124 ]
