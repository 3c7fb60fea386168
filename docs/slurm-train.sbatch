#!/bin/bash
# savn train on Slurm: 2 nodes x 4 GPUs, one torchrun per node (docs/distributed.md).
# Submit with `sbatch docs/slurm-train.sbatch`; when the time limit's notice stops the run,
# the job requeues itself and the next start resumes it.
#SBATCH --job-name=savn
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=1          # one torchrun per node; it starts the 4 GPU processes
#SBATCH --gpus-per-node=4
#SBATCH --cpus-per-task=32           # split between the node's 4 ranks (8 cores each)
#SBATCH --time=24:00:00
#SBATCH --signal=USR1@300            # preemption notice 5 minutes before the limit
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=runs/%x-%j.out

set -euo pipefail
RUN=runs/savn-dist                   # on a file system every node sees
HEAD=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
# torchrun forwards these to its workers (SIGUSR1 is not among its defaults).
export TORCHELASTIC_SIGNALS_TO_HANDLE=SIGTERM,SIGINT,SIGHUP,SIGQUIT,SIGUSR1
export TORCH_ELASTIC_SHUTDOWN_TIMEOUT=240  # then SIGKILL: time to finish the update and save
ARGS=(--config configs/quickstart.yaml --set train.num_envs=16)
if [ -f "$RUN/ckpt/latest.pt" ] || [ -f "$RUN/ckpt/previous.pt" ]; then
    ARGS=(--resume)                  # the run directory holds its own config
fi
LOG=$(mktemp)
srun --kill-on-bad-exit=1 torchrun \
    --nnodes="$SLURM_NNODES" --nproc_per_node=4 \
    --rdzv-backend=c10d --rdzv-endpoint="$HEAD:29500" --rdzv-id="$SLURM_JOB_ID" \
    -m savn train --run-dir "$RUN" --no-progress "${ARGS[@]}" 2>&1 | tee "$LOG"
# Rank 0 prints "stopped by SIGUSR1 ..." when a signal ended the run before its budget.
if grep -q "^stopped by" "$LOG"; then
    scontrol requeue "$SLURM_JOB_ID"
fi
