#!/bin/bash
# Issue 12: the paper's main comparison (tables 4-6) and ablations (table 7) at the public
# code's budget: 40k updates, batch 512, 3 seeds, every method with the paper's best HER
# rate per task (the configs' relabel_ratio: null), the same cosine learning-rate decay for
# every method (the issue-10 result), evaluation every 2,000 updates on 20 episodes and
# 100 final episodes. Resumable: run it again and finished runs are skipped. Every finished
# process's small files land in docs/results/runs/ (commit them); then
#     python recipes/report.py docs/results/runs --out docs/results/main --embed docs/results.md
#
#   STAGE=datasets  collect the six 1M datasets (G.3) into datasets/
#   STAGE=gofar     GoFAR, 3 seeds stacked per process, bf16 + compile (fast path)
#   STAGE=baselines WGCSL (bf16 + compile: equal in results, docs/performance.md), GCSL
#                   (3 seeds stacked per process), DDPG and AM (fp32 on FetchPush, bf16
#                   elsewhere after their bf16 checks), one seed per process, on the fast path
#   STAGE=bf16_checks  DDPG and AM (CHECK="ddpg am") in bf16 on FetchPush, 3 seeds, the
#                   comparison's budget (summaries to docs/results/bf16_check_<algorithm>):
#                   AM is the costliest baseline (5.6 GFLOP per update, 10 random actions;
#                   5.4 updates/s fp32, 12.2 bf16 on the fast path, docs/performance.md), DDPG
#                   the next (21.6 vs 40.9 member-updates/s stacked); if a check matches that
#                   method's fp32 runs of the comparison on FetchPush, its other tasks may train
#                   in bf16 (AM_PRECISION=bf16, DDPG_PRECISION=bf16), saving ~3.8 (AM) and
#                   ~0.7 (DDPG) core-hours per task
#   STAGE=wgcsl_policy WGCSL with the public code's later advantage form (Q(s_t, pi(s_t));
#                   the comparison, like the paper's numbers, uses G.1's Q(s_t, a_t), the
#                   wgcsl.yaml default), on $TASKS (default FetchPush FetchPickAndPlace),
#                   3 seeds, bf16 + compile, root runs/wgcsl_policy, summaries to
#                   docs/results/wgcsl_policy_advantage (evidence: the form explains WGCSL's
#                   FetchPush gap to the paper)
#   STAGE=noisy_expert  GCSL, GoFAR, WGCSL (NOISY_ALGORITHMS=...; ddpg too) on FetchPickAndPlace
#                   with the expert part's actions noised (NOISE=0.2; summaries to docs/results/noisy_expert02)
#   STAGE=long      GoFAR (gofar_paper) at the paper's 400k updates on FetchPush, one seed
#                   (summaries to docs/results/long_400k)
#   STAGE=dclaw_her GoFAR (gofar_paper) with hindsight relabelling (RATIO=0.2) on DClawTurn
#                   (summaries to docs/results/dclaw_her): does relabelling close its gap to DDPG?
#   STAGE=ablations GoFAR (HER), (Binary), (KL) on the Fetch manipulation tasks, beside
#                   GoFAR's public-code profile (gofar) that they are variants of
#   STAGE=kl_fullgrad  GoFAR (KL) with the full dual gradient (algorithm.delay_value=false) on
#                   $TASKS (default FetchPush), 3 seeds, summaries to docs/results/kl_fullgrad:
#                   does the KL collapse go away without the public code's delayed target?
#   STAGE=binary_paper GoFAR (Binary) in the paper's profile (gofar_paper, variant gofar_binary)
#                   on $TASKS (default FetchPush), 3 seeds, summaries to docs/results/binary_paper:
#                   is Binary's lead over the discriminator reward a property of the profile?
# JOBS=N processes at once (default: the cores), THREADS=N torch threads each (default:
# cores / JOBS); TASKS="..." a subset of the six tasks; DRY=1 prints the commands only.
set -euo pipefail
cd "$(dirname "$0")/../../.." && . .venv/bin/activate
JOBS=${JOBS:-$(nproc)}
default_tasks="FetchReach FetchPush FetchPickAndPlace FetchSlide HandReach DClawTurn"
[ "${STAGE:-}" = wgcsl_policy ] && default_tasks="FetchPush FetchPickAndPlace"
case "${STAGE:-}" in kl_fullgrad|binary_paper) default_tasks=FetchPush;; esac
TASKS=${TASKS:-$default_tasks}
dataset_of() {  # a task's G.3 dataset: 1M random, or 100k expert + 900k random
  case $1 in FetchReach|DClawTurn) echo datasets/$1-random-1M;; *) echo datasets/$1-mix-1M;; esac
}
data=""  # the datasets of the tasks in $TASKS
for t in $TASKS; do data="$data --dataset $t=$(dataset_of $t)"; done
budget="updates=40000 eval.every=2000 eval.episodes=20 eval.final_episodes=100 checkpoint.every=2000 lr_schedule=cosine"
sweep_to() {  # ROOT SUMMARIES [recipes/sweep.py arguments]: a sweep into its own root and summaries
  local root=$1 summaries=$2; shift 2
  python -u recipes/sweep.py ${DRY:+--dry-run} ${THREADS:+--threads $THREADS} --root "$root" --summaries "$summaries" "$@"
}
seeds3="--seeds 0 1 2 --jobs $JOBS"
sweep="sweep_to runs/main docs/results/runs $seeds3"  # the comparison's runs
case "${STAGE:-gofar}" in
  datasets)  # in the order of $TASKS; one worker (the other cores train)
    for t in $TASKS; do
      case $t in
        FetchReach|DClawTurn)
          [ -e datasets/$t-random-1M ] || python -u recipes/collect.py --task $t --transitions 1000000 --workers 1 --out datasets/$t-random-1M ;;
        HandReach)  # its expert's IK runs in OpenBLAS, whose kernels differ per CPU: the committed
          # checksum is the SkylakeX (AVX512) kernels' (docs/data.md)
          [ -e datasets/$t-mix-1M ] || OPENBLAS_CORETYPE=${OPENBLAS_CORETYPE:-SkylakeX} python -u recipes/collect.py \
            --task $t --transitions 1000000 --mixture expert=0.1 random=0.9 --workers 1 --out datasets/$t-mix-1M ;;
        *)
          [ -e datasets/$t-mix-1M ] || python -u recipes/collect.py --task $t --transitions 1000000 --mixture expert=0.1 random=0.9 --workers 1 --out datasets/$t-mix-1M ;;
      esac
    done ;;
  gofar)
    $sweep --algorithms gofar_paper --tasks $TASKS $data --stack 3 -- $budget precision=bf16 compile=true ;;
  baselines)  # BASELINES="wgcsl gcsl ddpg am" (default) or a subset, in this order
    for a in ${BASELINES:-wgcsl gcsl ddpg am}; do
      case $a in
        wgcsl) $sweep --algorithms wgcsl --tasks $TASKS $data --stack 3 -- $budget precision=bf16 compile=true ;;
        gcsl) $sweep --algorithms gcsl --tasks $TASKS $data --stack 3 -- $budget ;;
        # DDPG and AM one seed per process: stacking gains them nothing (member-updates/s,
        # docs/performance.md: DDPG 23.0 single vs 21.6 stacked, AM 5.4 vs 5.1), and a
        # shorter process loses less to an interrupted session (runs/ is not committed)
        # DDPG and AM: fp32 on FetchPush (trained first), bf16 elsewhere since their bf16
        # checks (docs/performance.md: level for DDPG; more return for AM, p = 0.018, so bf16
        # can only flatter AM elsewhere); DDPG_PRECISION / AM_PRECISION override both,
        # DDPG_STACK / AM_STACK the seeds per process
        ddpg|am) u=${a^^}; precision_var=${u}_PRECISION; stack_var=${u}_STACK
              for t in $TASKS; do
                [ $t = FetchPush ] && p=fp32 || p=bf16
                $sweep --algorithms $a --tasks $t --dataset $t=$(dataset_of $t) --stack ${!stack_var:-1} -- $budget precision=${!precision_var:-$p}
              done ;;
        *) echo "unknown baseline $a" >&2; exit 2 ;;
      esac
    done ;;
  bf16_checks)
    for a in ${CHECK:-ddpg am}; do
      sweep_to runs/bf16_check_$a docs/results/bf16_check_$a \
        $seeds3 --algorithms $a --tasks FetchPush \
        --dataset FetchPush=datasets/FetchPush-mix-1M --stack 1 -- $budget precision=bf16
    done ;;
  wgcsl_policy)
    sweep_to runs/wgcsl_policy docs/results/wgcsl_policy_advantage \
      $seeds3 --algorithms wgcsl --tasks $TASKS \
      $data --stack 3 -- $budget precision=bf16 compile=true algorithm.advantage=policy ;;
  ablations)
    manip=$(for t in $TASKS; do case $t in FetchPush|FetchPickAndPlace|FetchSlide) echo $t;; esac; done)
    # gofar: the public-code profile the variants are built on, table 7's GoFAR column
    # (FetchPush / FetchPickAndPlace: the issue-10 runs at this budget, committed here)
    $sweep --algorithms gofar gofar_her gofar_binary gofar_kl --tasks $manip \
      $data --stack 3 -- $budget precision=bf16 compile=true
    # GoFAR (KL) with the public code's unstable form (its own root: the same run names; it
    # diverges within ~100 updates, fp32 too: the semi-gradient dual drives V up until
    # log(mean(exp(.))) underflows to log 0; results.md#gofar-kl)
    sweep_to runs/main/kl_public docs/results/runs/kl_public \
      $seeds3 --algorithms gofar_kl \
      --tasks $manip $data --stack 3 -- $budget precision=bf16 compile=true algorithm.divergence=kl_public \
      'label="GoFAR (KL, public form)"' ;;
  kl_fullgrad)  # GoFAR (KL) without the delayed target: V's level gets the gradient gamma - 1
    # from the linear term as well as the exp term's pull, so V cannot run away (results.md#gofar-kl)
    sweep_to runs/kl_fullgrad docs/results/kl_fullgrad \
      $seeds3 --algorithms gofar_kl --tasks $TASKS \
      $data --stack 3 -- $budget precision=bf16 compile=true algorithm.delay_value=false \
      'label="GoFAR (KL, full gradient)"' ;;
  binary_paper)  # the task reward in place of the discriminator, in the comparison's GoFAR profile
    sweep_to runs/binary_paper docs/results/binary_paper \
      $seeds3 --algorithms gofar_paper --tasks $TASKS \
      $data --stack 3 -- $budget precision=bf16 compile=true algorithm.variant=gofar_binary \
      'label="GoFAR (Binary, paper profile)"' ;;
  dclaw_her)  # evidence for the DClawTurn gap (DDPG 0.92, GoFAR 0.05): the comparison's GoFAR
    # (gofar_paper, no relabelling) with hindsight relabelling at DDPG's DClawTurn rate
    # (RATIO, default 0.2), 3 seeds stacked; summaries to docs/results/dclaw_her
    sweep_to runs/dclaw_her docs/results/dclaw_her \
      $seeds3 --algorithms gofar_paper \
      --tasks DClawTurn --dataset DClawTurn=$(dataset_of DClawTurn) --stack 3 -- $budget \
      precision=bf16 compile=true algorithm.relabel_ratio=${RATIO:-0.2} ;;
  noisy_expert)  # evidence for the FetchPickAndPlace gap: the same mixture with the scripted
    # expert's actions noised (std ${NOISE:-0.2}); do GCSL / WGCSL lose more than GoFAR?
    n=${NOISE:-0.2}; d=datasets/FetchPickAndPlace-mixnoise${n/./}-1M
    [ -e $d ] || python -u recipes/collect.py --task FetchPickAndPlace --transitions 1000000 \
      --mixture expert=0.1 random=0.9 --expert-noise $n --workers 1 --out $d
    for a in ${NOISY_ALGORITHMS:-gcsl gofar_paper wgcsl}; do
      # (NOISY_ALGORITHMS=ddpg: does DDPG's over-estimation of out-of-data actions shrink
      # on the wider expert actions? bf16 and one seed per process, as in the comparison)
      case $a in gcsl) extra="" st=3;; ddpg) extra="precision=bf16" st=1;; *) extra="precision=bf16 compile=true" st=3;; esac
      sweep_to runs/noisy_expert$n docs/results/noisy_expert${n/./} \
        $seeds3 --algorithms $a \
        --tasks FetchPickAndPlace --dataset FetchPickAndPlace=$d --stack $st -- $budget $extra
    done ;;
  long)  # item 6: GoFAR at the paper's 400k updates, FetchPush, seed 0 (one process, ~2.5-4.5 h
    # here: start it first in a session; runs/ is not committed, so it must finish within one)
    sweep_to runs/long docs/results/long_400k \
      --seeds 0 --jobs 1 --algorithms gofar_paper --tasks FetchPush \
      --dataset FetchPush=datasets/FetchPush-mix-1M --stack 1 -- updates=400000 eval.every=20000 \
      eval.episodes=20 eval.final_episodes=100 checkpoint.every=10000 lr_schedule=cosine precision=bf16 compile=true ;;
  *) echo "unknown STAGE=$STAGE" >&2; exit 2 ;;
esac; exit  # on the same line: bash parses it with the case, so editing this file
# while a stage runs cannot make the running copy read shifted bytes after the stage ends
