#!/usr/bin/env bash
# benchmark.sh: multi-seed sweeps of any agent (seeds x env ids x flag grids), run locally by a pool of
# workers or submitted as one SLURM array job. Run `./benchmark.sh --help` for the options.
set -euo pipefail

SELF="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)/$(basename "${BASH_SOURCE[0]}")"

usage() {
    cat <<'EOF'
Usage: ./benchmark.sh [options] -- COMMAND...

Runs COMMAND once per env id x grid combination x seed, appending
`--env-id ENV --seed SEED` (and the grid's flags) to it, e.g.

  ./benchmark.sh --env-ids HalfCheetah-v4 Hopper-v4 --seeds 1 2 3 --workers 2 \
      -- python td3_gpt.py --conditioning obs_only --sharing frozen

Sweep options:
  --env-ids ID...      env ids, each run gets `--env-id ID` (default: none, the command's own env)
  --seeds N...         seeds, each run gets `--seed N` (default: 1 2 3)
  --grid KEY=V1,V2,..  run every value as `--KEY V` (underscores in KEY become dashes); several
                       --grid options expand to every combination. A run with a grid gets
                       `--exp-name NAME+KEY=V+...` (NAME: the command's --exp-name or the script's
                       name), so its run folder runs/{env}__{exp_name}__{seed}__{time} tells the
                       combinations apart. A grid of one value is a labelled fixed flag.
  --workers N          runs at a time (default: 1; with --slurm: the array's %N throttle)
  --sweep-dir DIR      where each run's record goes (default: runs/sweeps/SCRIPT_NAME)
  --dry-run            print the commands, one a line, and run nothing
  --force              run again the runs that finished
  --status             report on the sweep's runs (all runs in --sweep-dir without a COMMAND)
  --no-check           skip the check that the command's script exists and takes every flag given
  -h, --help           this text

SLURM options (one `sbatch --array` job, one array task per run that has not finished):
  --slurm              submit instead of running here (the sweep dir must be on a shared disk)
  --partition P        #SBATCH --partition=P
  --time T             #SBATCH --time=T (e.g. 24:00:00)
  --cpus N             #SBATCH --cpus-per-task=N (each run's OMP_NUM_THREADS defaults to N)
  --gpus N             #SBATCH --gres=gpu:N
  --mem M              #SBATCH --mem=M (e.g. 16G)
  --setup CMD          a shell line run before each task, e.g. "source .venv/bin/activate"
  --job-name NAME      #SBATCH --job-name (default: the sweep dir's name)
  --sbatch-args ARGS   more sbatch options, e.g. "--account=abc --qos=long"
  --wait               wait for the job to end (sbatch --wait), then report as a local sweep does

Each run has a record folder DIR/{env}__{exp_name}__{seed}__{hash of the command}/ holding `cmd`
(the command line), `cwd`, `log` (stdout and stderr), `exit_code` (written when the run ends),
`seconds` (wall time of the attempts that ended), `host` and `run_dir` (the tensorboard folder
the run wrote). Re-running the same sweep skips the runs whose exit_code is 0 and runs the others
again. A run that did not finish (killed, a job's time limit, a preemption, a reboot, a failure)
continues from the newest checkpoint.pt in its run folder (`--resume`: the same folder, the same
tensorboard log, the steps after that checkpoint dropped from it), so give sweeps whose runs
take hours `--save-model --save-buffer --checkpoint-freq N`; without a checkpoint it starts
again; the agents write one at the step where SIGTERM (a time limit's, a preemption's) stops
them. A failed run does not stop the others; failures are listed at the end and the exit status
is then 1. With --slurm every array task may be requeued: a preempted task continues when it
runs again, and with --time a task requeues itself 5 minutes before its time limit.
Each run gets OMP_NUM_THREADS=1 unless it is set (with --slurm: --cpus). A run is never started twice at once:
while one process runs a record (it holds the record's `lock`, with flock), another sweep over it says BUSY and
leaves it alone, and a run that another sweep finished meanwhile is SKIPPED.
Figures and tables: python -m results report DIR
EOF
}

die() { echo "benchmark.sh: error: $*" >&2; exit 2; }
note() { echo "benchmark.sh: $*" >&2; }

# ---- one run (workers and SLURM array tasks call the script with --run-one RECORD) -------------
run_folder() {  # the newest run folder the record's run made since it started: runs/{env}__{exp_name}__{seed}__{time}
    local rec="$1" env exp seed found
    { read -r env; read -r exp; read -r seed; } < "$rec/name"
    found=$(find runs -maxdepth 1 -type d -name "${env:-*}__${exp}__${seed}__*" -newer "$rec/started" \
        -printf '%T@ %p\n' 2>/dev/null | sort -n | tail -n 1 | cut -d' ' -f2-) || true
    if [[ -n "$found" ]]; then echo "$PWD/$found"; fi
}

run_one() {
    local rec="$1" rc start dir="" cmd seconds=0
    # one process per record at a time: a second sweep over the same records (another terminal, a requeued task whose
    # first attempt still runs) leaves a running run alone instead of writing its folder and log twice
    if command -v flock > /dev/null; then
        exec 9> "$rec/lock"
        if ! flock -n 9; then
            echo "BUSY    $(basename "$rec") (another process runs it: $rec/lock is held; left alone)"
            return 0
        fi
    fi
    # a run that another process finished after this sweep listed it (a second sweep over the same records) is done:
    # left alone, unless this sweep runs it again on purpose (--force)
    if [[ "${BENCHMARK_FORCE:-0}" != 1 && "$(cat "$rec/exit_code" 2>/dev/null)" == 0 ]]; then
        echo "SKIPPED $(basename "$rec") (finished meanwhile by another process; left alone)"
        return 0
    fi
    cd "$(cat "$rec/cwd")"
    cmd="$(cat "$rec/cmd")"
    # a run that started before and did not finish (killed, preempted, out of time, failed) continues from the newest
    # checkpoint.pt in its run folder, in that folder and its tensorboard log; without one it starts again
    if [[ -f "$rec/started" && "$(cat "$rec/exit_code" 2>/dev/null)" != 0 ]]; then
        dir=$(cat "$rec/run_dir" 2>/dev/null || run_folder "$rec")
        [[ -n "$dir" && -f "$dir/checkpoint.pt" ]] || dir=""
    fi
    rm -f "$rec/exit_code"
    hostname > "$rec/host"
    if [[ -n "$dir" ]]; then
        echo "$dir" > "$rec/run_dir"  # known now: a kill of this attempt continues from it too
        seconds=$(cat "$rec/seconds" 2>/dev/null || echo 0)
        cmd+=" --resume $(printf '%q' "$dir/checkpoint.pt")"
        echo "benchmark.sh: continuing from $dir/checkpoint.pt ($(date -Is))" >> "$rec/log"
    else
        rm -f "$rec/run_dir" "$rec/seconds" "$rec/log"
        touch "$rec/started"
    fi
    start=$(date +%s)
    export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
    export PYTHONUNBUFFERED=1  # every line a Python run prints reaches its log when printed (the agents see to it too)
    rc=0
    bash -c "$cmd" >> "$rec/log" 2>&1 < /dev/null 9>&- || rc=$?  # 9>&-: no process the run starts keeps the lock
    echo $(( seconds + $(date +%s) - start )) > "$rec/seconds"
    [[ -n "$dir" ]] || dir=$(run_folder "$rec")
    if [[ -n "$dir" ]]; then echo "$dir" > "$rec/run_dir"; fi
    echo "$rc" > "$rec/exit_code"  # written last: a record with an exit_code is complete
    if [[ "$rc" == 0 ]]; then echo "done    $(basename "$rec") ($(cat "$rec/seconds")s)"; return 0; fi
    echo "FAILED  $(basename "$rec") (exit $rc, log: $rec/log)"
    return 1
}

if [[ "${1:-}" == "--run-one" ]]; then  # exit status 1 for a failed run (SLURM then marks the task FAILED)
    [[ $# -eq 2 ]] || die "--run-one takes one record folder"
    run_one "$2"
    exit 0
fi

# ---- options ---------------------------------------------------------------------------------
env_ids=() seeds=(1 2 3) grid_keys=() grid_values=() workers=1 workers_given=0
sweep_dir="" dry_run=0 force=0 status=0 check=1
slurm=0 partition="" time_limit="" cpus="" gpus="" mem="" setup="" job_name="" sbatch_args="" wait=0
command=()

need_value() { [[ $# -ge 2 && "$2" != --* ]] || die "$1 needs a value"; }
while [[ $# -gt 0 ]]; do
    case "$1" in
        --env-ids) env_ids=(); shift; while [[ $# -gt 0 && "$1" != --* ]]; do env_ids+=("$1"); shift; done
            [[ ${#env_ids[@]} -gt 0 ]] || die "--env-ids needs at least one id"; continue ;;
        --seeds) seeds=(); shift; while [[ $# -gt 0 && "$1" != --* ]]; do seeds+=("$1"); shift; done
            [[ ${#seeds[@]} -gt 0 ]] || die "--seeds needs at least one seed"; continue ;;
        --grid) need_value "$@"
            [[ "$2" =~ ^([A-Za-z0-9_-]+)=(.+)$ ]] || die "--grid $2: write KEY=VALUE1,VALUE2,..."
            grid_keys+=("${BASH_REMATCH[1]}"); grid_values+=("${BASH_REMATCH[2]}"); shift 2 ;;
        --workers) need_value "$@"; workers="$2"; workers_given=1; shift 2 ;;
        --sweep-dir) need_value "$@"; sweep_dir="$2"; shift 2 ;;
        --dry-run) dry_run=1; shift ;;
        --force) force=1; shift ;;
        --status) status=1; shift ;;
        --no-check) check=0; shift ;;
        --slurm) slurm=1; shift ;;
        --partition) need_value "$@"; partition="$2"; shift 2 ;;
        --time) need_value "$@"; time_limit="$2"; shift 2 ;;
        --cpus) need_value "$@"; cpus="$2"; shift 2 ;;
        --gpus) need_value "$@"; gpus="$2"; shift 2 ;;
        --mem) need_value "$@"; mem="$2"; shift 2 ;;
        --setup) [[ $# -ge 2 ]] || die "--setup needs a value"; setup="$2"; shift 2 ;;
        --job-name) need_value "$@"; job_name="$2"; shift 2 ;;
        --sbatch-args) [[ $# -ge 2 ]] || die "--sbatch-args needs a value"; sbatch_args="$2"; shift 2 ;;
        --wait) wait=1; shift ;;
        -h|--help) usage; exit 0 ;;
        --) shift; command=("$@"); break ;;
        *) die "unknown option $1 (the command goes after --; see --help)" ;;
    esac
done
[[ "$workers" =~ ^[1-9][0-9]*$ ]] || die "--workers must be a positive integer (got $workers)"
for s in "${seeds[@]}"; do [[ "$s" =~ ^[0-9]+$ ]] || die "--seeds takes integers (got $s)"; done

# the agent script (the first argument ending in .py), its name, and flags the command must not repeat
script="" exp_name="" cmd_env=""
for i in "${!command[@]}"; do
    arg="${command[$i]}"
    if [[ -z "$script" && "$arg" == *.py ]]; then script="$arg"; script_index=$i; fi
    case "$arg" in
        --exp-name|--exp_name) exp_name="${command[$((i + 1))]:-}" ;;
        --exp-name=*|--exp_name=*) exp_name="${arg#*=}" ;;
        --env-id|--env_id) cmd_env="${command[$((i + 1))]:-}"
            [[ ${#env_ids[@]} -eq 0 ]] || die "the command has --env-id and --env-ids is given: keep one" ;;
        --env-id=*|--env_id=*) cmd_env="${arg#*=}"
            [[ ${#env_ids[@]} -eq 0 ]] || die "the command has --env-id and --env-ids is given: keep one" ;;
        --seed|--seed=*) die "the command has --seed: give the seeds with --seeds" ;;
    esac
done
for key in "${grid_keys[@]}"; do
    for arg in "${command[@]}"; do
        arg="${arg%%=*}"
        [[ "${arg//_/-}" != "--${key//_/-}" ]] || die "the command has $arg and --grid sets it: keep one"
    done
done
stem=$(basename "${script:-sweep}" .py)
base_name="${exp_name:-$stem}"
[[ -n "$sweep_dir" ]] || sweep_dir="runs/sweeps/$stem"
[[ "$sweep_dir" == /* ]] || sweep_dir="$PWD/$sweep_dir"

if [[ ${#command[@]} -eq 0 ]]; then
    [[ "$status" == 1 ]] || { usage >&2; die "no command given (put it after --)"; }
fi

# ---- expand: env ids x grid combinations x seeds ------------------------------------------------
combos=("")  # each: space-separated value indices, one per grid key
for g in "${!grid_keys[@]}"; do
    IFS=, read -r -a values <<< "${grid_values[$g]}"
    next=()
    for c in "${combos[@]}"; do for v in "${!values[@]}"; do next+=("$c $v"); done; done
    combos=("${next[@]}")
done
[[ ${#env_ids[@]} -gt 0 ]] && envs=("${env_ids[@]}") || envs=("")

quote() { local out; printf -v out '%q ' "$@"; echo "${out% }"; }
sanitize() { echo "$1" | tr -c 'A-Za-z0-9._+=,\n-' '_'; }

lines=() ids=() names=()  # per run: command line, record id, and env / exp_name / seed (one a line)
for env in "${envs[@]}"; do
    for c in "${combos[@]}"; do
        read -r -a idx <<< "$c"
        flags=() label="$base_name"
        for g in "${!grid_keys[@]}"; do
            IFS=, read -r -a values <<< "${grid_values[$g]}"
            key="${grid_keys[$g]}" value="${values[${idx[$g]}]}"
            flags+=("--${key//_/-}" "$value")
            label+="+$key=$value"
        done
        run_exp="$base_name" cmd=("${command[@]}")
        if [[ ${#grid_keys[@]} -gt 0 ]]; then
            run_exp=$(sanitize "$label")
            if [[ -n "$exp_name" ]]; then  # replace the command's own --exp-name
                for i in "${!cmd[@]}"; do
                    case "${cmd[$i]}" in
                        --exp-name|--exp_name) cmd[$((i + 1))]="$run_exp" ;;
                        --exp-name=*|--exp_name=*) cmd[$i]="--exp-name=$run_exp" ;;
                    esac
                done
            else
                flags+=(--exp-name "$run_exp")
            fi
        fi
        [[ -n "$env" ]] && flags+=(--env-id "$env")
        for seed in "${seeds[@]}"; do
            printf -v line '%q ' "${cmd[@]}" "${flags[@]}" --seed "$seed"
            line="${line% }"
            run_env="${env:-$cmd_env}"
            hash=$(printf '%s' "$line" | md5sum | cut -c1-8)
            lines+=("$line")
            ids+=("$(sanitize "${run_env:-run}__${run_exp}__${seed}")__$hash")
            names+=("${run_env}"$'\n'"${run_exp}"$'\n'"${seed}")
        done
    done
done

dups=$(printf '%s\n' "${ids[@]}" | sort | uniq -d | head -n 1)
[[ -z "$dups" ]] || die "the sweep has the same run twice ($dups): a seed, env id or grid value is repeated"

# ---- the sbatch script ---------------------------------------------------------------------------
sbatch_script() {  # $1: tasks file, $2: number of tasks
    local array="0-$(( $2 - 1 ))"
    [[ "$workers_given" == 1 ]] && array+="%$workers"
    echo "#!/usr/bin/env bash"
    echo "#SBATCH --job-name=${job_name:-$(basename "$sweep_dir")}"
    echo "#SBATCH --array=$array"
    echo "#SBATCH --output=$sweep_dir/slurm/%A_%a.out"
    [[ -n "$partition" ]] && echo "#SBATCH --partition=$partition"
    [[ -n "$time_limit" ]] && echo "#SBATCH --time=$time_limit"
    [[ -n "$cpus" ]] && echo "#SBATCH --cpus-per-task=$cpus"
    [[ -n "$gpus" ]] && echo "#SBATCH --gres=gpu:$gpus"
    [[ -n "$mem" ]] && echo "#SBATCH --mem=$mem"
    echo "#SBATCH --requeue"  # a preempted task runs again and continues its run from the last checkpoint
    [[ -n "$time_limit" ]] && echo "#SBATCH --signal=B:USR1@300"  # 5 minutes before the limit: requeue, below
    echo "set -eo pipefail"
    echo "cd $(printf '%q' "$PWD")"
    [[ -n "$setup" ]] && echo "$setup"
    echo "set -u"
    echo 'export OMP_NUM_THREADS="${OMP_NUM_THREADS:-${SLURM_CPUS_PER_TASK:-1}}"'
    echo "export BENCHMARK_FORCE=$force"
    echo "mapfile -t records < $(printf '%q' "$1")"
    echo 'trap '"'"'scontrol requeue "${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}"'"'"' USR1'
    echo "$(printf '%q' "$SELF") --run-one \"\${records[\$SLURM_ARRAY_TASK_ID]}\" &"
    echo 'wait $!  # in the background, so that the trap runs when the signal comes'
}

if [[ "$dry_run" == 1 ]]; then
    printf '%s\n' "${lines[@]}"
    [[ -n "$script" && ! -f "$script" ]] && note "note: $script does not exist (yet): a real run would stop here"
    if [[ "$slurm" == 1 ]]; then
        echo "# sbatch script (one array task per run that has not finished):"
        sbatch_script "$sweep_dir/slurm/TIMESTAMP.tasks" "${#lines[@]}"
    fi
    exit 0
fi

# ---- report --------------------------------------------------------------------------------------
report() {  # record folders...; prints a summary, returns 1 if any run failed or has not ended
    local rec ok=0 bad=()
    for rec in "$@"; do
        if [[ "$(cat "$rec/exit_code" 2>/dev/null)" == 0 ]]; then ok=$((ok + 1)); else bad+=("$rec"); fi
    done
    echo "benchmark.sh: $# runs: $ok finished, ${#bad[@]} failed or not ended (records: $sweep_dir)"
    for rec in "${bad[@]}"; do
        if [[ -f "$rec/exit_code" ]]; then echo "  FAILED (exit $(cat "$rec/exit_code")): $(cat "$rec/cmd")"
        elif [[ -f "$rec/started" ]]; then echo "  NOT ENDED (running or killed): $(cat "$rec/cmd")"
        else echo "  NOT STARTED: $(cat "$rec/cmd")"; fi
        if [[ -s "$rec/log" ]]; then
            echo "    log: $rec/log"
            tail -n 5 "$rec/log" | sed 's/^/    | /'
        fi
    done
    [[ ${#bad[@]} -eq 0 ]]
}

if [[ "$status" == 1 ]]; then
    recs=()
    if [[ ${#command[@]} -eq 0 ]]; then
        for r in "$sweep_dir"/*/; do [[ -f "$r/cmd" ]] && recs+=("${r%/}"); done
    else
        for id in "${ids[@]}"; do [[ -d "$sweep_dir/$id" ]] && recs+=("$sweep_dir/$id"); done
    fi
    [[ ${#recs[@]} -gt 0 ]] || die "no runs recorded in $sweep_dir"
    report "${recs[@]}" && exit 0 || exit 1
fi

# ---- which runs are to run: those without a record of exit code 0 ---------------------------------
records=() todo=()
for id in "${ids[@]}"; do
    rec="$sweep_dir/$id"
    records+=("$rec")
    if [[ "$force" == 1 || "$(cat "$rec/exit_code" 2>/dev/null)" != 0 ]]; then todo+=("$rec"); fi
done

# ---- checks before any run: the script exists and takes every flag ---------------------------------
if [[ "$check" == 1 && -n "$script" && ${#todo[@]} -gt 0 ]]; then
    [[ -f "$script" ]] || die "$script not found (from $PWD): that agent is not written yet, or the path is wrong"
    help=$(timeout 300 "${command[@]:0:$((script_index + 1))}" --help 2>/dev/null) || help=""
    if [[ -z "$help" ]]; then
        note "note: '$(quote "${command[@]:0:$((script_index + 1))}") --help' did not run here: flags not checked"
    else
        for word in "${command[@]}" "${flags[@]}" --seed; do  # every run has these flags
            [[ "$word" == --* ]] || continue
            flag="${word%%=*}"
            grep -qE -- "(^|[^A-Za-z0-9_-])${flag}([^A-Za-z0-9_-]|$)" <<< "$help" \
                || die "$script does not take $flag (it is not in its --help): not written yet, or a typo"
        done
    fi
fi

# ---- records: cmd, cwd and name of each run ------------------------------------------------------------
for i in "${!lines[@]}"; do
    rec="${records[$i]}"
    mkdir -p "$rec"
    printf '%s\n' "${lines[$i]}" > "$rec/cmd"
    printf '%s\n' "$PWD" > "$rec/cwd"
    printf '%s\n' "${names[$i]}" > "$rec/name"
done
skipped=$(( ${#records[@]} - ${#todo[@]} ))
[[ "$skipped" -gt 0 ]] && note "$skipped of ${#records[@]} runs finished earlier: skipped (--force runs them again)"

if [[ "$slurm" == 1 ]]; then
    command -v sbatch > /dev/null || die "sbatch not found: --slurm needs a SLURM client on this host"
    if [[ ${#todo[@]} -gt 0 ]]; then
        mkdir -p "$sweep_dir/slurm"
        stamp=$(date +%Y%m%d-%H%M%S)-$$
        tasks="$sweep_dir/slurm/$stamp.tasks" job="$sweep_dir/slurm/$stamp.sbatch"
        printf '%s\n' "${todo[@]}" > "$tasks"
        sbatch_script "$tasks" "${#todo[@]}" > "$job"
        wait_flag=()
        if [[ "$wait" == 1 ]]; then wait_flag=(--wait); fi
        # shellcheck disable=SC2086  # --sbatch-args is split into words on purpose
        job_id=$(sbatch --parsable "${wait_flag[@]}" $sbatch_args "$job") \
            || { [[ "$wait" == 1 && -n "${job_id:-}" ]] || die "sbatch failed (job script: $job)"; }
        note "submitted SLURM array job ${job_id%%;*} with ${#todo[@]} tasks (job script: $job)"
    fi
    if [[ "$wait" == 0 ]]; then
        note "follow it with: squeue; $(quote "$0" --status --sweep-dir "$sweep_dir")"
        exit 0
    fi
else
    if [[ ${#todo[@]} -gt 0 ]]; then
        note "running ${#todo[@]} runs, $workers at a time (records: $sweep_dir)"
        printf '%s\0' "${todo[@]}" | BENCHMARK_FORCE="$force" xargs -0 -n 1 -P "$workers" "$SELF" --run-one || true
    fi
fi
report "${records[@]}" && exit 0 || exit 1
