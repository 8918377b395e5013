#!/usr/bin/env bash
# The search over layouts of docs/results.md ("A controller that generalises", issue 22), as run.
#
#   bash experiments/studies_server.sh start           # the PostgreSQL server that keeps the studies
#   bash experiments/general_study.sh search [URL]     # 2 background workers: ZL; then Q-4, Q-32
#   bash experiments/general_study.sh status [URL]     # trials per study
#   bash experiments/general_study.sh analyse [URL]    # export the top sets, validate on fresh rooms
#
# URL defaults to the studies server's (postgresql://tuner@127.0.0.1:5433/zlstudies). Training
# rooms: paper + sparse:0-4 + dense:0-4 + corridors:0-4 (16 layouts); every set: 4 repetitions
# per layout (2 seed blocks of 2, the median pruner after the first), 150 trials x 400 moves;
# 16 rounds of 64 sets = 1,024 sets per agent family, the same for ZL, Q-4 and Q-32. Workers run
# under `nice -n 19` (the machine is shared). A worker that is killed loses no completed set:
# `search` again resumes every study where it stopped (the RUNNING trials of a dead worker are
# failed and re-enqueued; the rounds already completed count, see ROUNDS below).
set -euo pipefail
cd "$(dirname "$0")/.."
step=${1:?usage: general_study.sh search|status|analyse [URL]}
url=${2:-$(bash experiments/studies_server.sh url)}
[ -n "$url" ] || url=$(bash experiments/studies_server.sh url)
LAYOUTS="paper,sparse:0-4,dense:0-4,corridors:0-4"
ROUNDS=16          # per family: 16 x 64 = 1,024 sets
COMMON=(--layouts "$LAYOUTS" --reps 4 --seed-blocks 2 --batch 64 --trials 150 --moves 400)
name() { echo "general-$1-p+sdc0-4-r4-150x400"; }
logs=results/general_study
mkdir -p "$logs"

remaining() {   # rounds still to run for a study: ROUNDS minus the complete/pruned rounds stored
    python - "$url" "$(name "$1")" "$ROUNDS" <<'PY'
import sys, optuna
from optuna.trial import TrialState
optuna.logging.set_verbosity(optuna.logging.ERROR)
url, name, rounds = sys.argv[1], sys.argv[2], int(sys.argv[3])
try:
    st = optuna.load_study(study_name=name, storage=url)
    done = len(st.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED)))
except KeyError:
    done = 0
print(max(0, rounds - done // 64))
PY
}

run_kind() {    # one worker's search of one kind, resumed where it stopped
    local kind=$1 seed=$2 left
    left=$(remaining "$kind")
    [ "$left" -gt 0 ] || { echo "$kind: all $ROUNDS rounds done"; return 0; }
    PYTHONPATH=$PWD nice -n 19 python fitting/search.py --kind "$kind" --storage "$url" \
        --study-name "$(name "$kind")" "${COMMON[@]}" --rounds "$left" --seed "$seed" \
        --no-progress >>"$logs/$kind.log" 2>&1
}

case "$step" in
search)
    nohup bash experiments/general_study.sh _worker "$url" zl 21 >/dev/null 2>&1 &
    echo "ZL worker: pid $!"
    nohup bash experiments/general_study.sh _worker "$url" q4 23 q32 24 >/dev/null 2>&1 &
    echo "Q worker (Q-4, then Q-32): pid $!"
    echo "logs: $logs/{zl,q4,q32}.log; rerun this command to resume after a stop"
    ;;
_worker)        # internal: _worker URL KIND SEED [KIND SEED ...], one after the other
    shift 2
    while [ $# -ge 2 ]; do run_kind "$1" "$2"; shift 2; done
    ;;
status)
    for kind in zl q4 q32; do echo "$(name "$kind"): $(remaining "$kind") of $ROUNDS rounds left"; done
    ;;
analyse)
    params=experiments/params
    for kind in zl q4 q32; do
        PYTHONPATH=$PWD python fitting/search.py --kind "$kind" --storage "$url" \
            --study-name "$(name "$kind")" "${COMMON[@]}" --rounds 0 --export-top 5 --out "$params"
    done
    PYTHONPATH=$PWD python experiments/validate.py --params "$params"/*_tuned_general_*.json \
        --layouts paper,open,field,grid --families sparse,dense,corridors,random \
        --family-layouts 50 --reps 50 --out docs/results/validation_general
    ;;
*)
    echo "general_study.sh: unknown step '$step'; expected search, status or analyse" >&2
    exit 2
    ;;
esac
