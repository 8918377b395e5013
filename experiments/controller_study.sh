#!/usr/bin/env bash
# The controller study of docs/results.md ("Can ZL avoid obstacles?"), end to end, as it was run.
#
#   bash experiments/controller_study.sh search  URL   # the searches: 2 ZL workers, Q-4, Q-32 (background)
#   bash experiments/controller_study.sh analyse URL   # export, ablation, validation, diagnosis
#
# URL: an Optuna storage that all workers share and that outlives them: sqlite:///results/search.db
# on one machine, or a PostgreSQL server of your own for several. NOT the server of .ci/postgres.sh
# in its default folder: that is the test suite's throwaway, and every `start` wipes its folder
# ($ZLTORCH_PG_DIR, default /tmp/zltorch-ci-pg). The study database of docs/results.md was lost
# that way when the tests started their server again; its top sets had been exported. To use it
# anyway, give it a folder of its own and start it once:
#   ZLTORCH_PG_DIR=$PWD/results/pg eval "$(bash .ci/postgres.sh start)"; URL=$ZLTORCH_TEST_POSTGRES_URL Each search is 16 rounds of 64 sets x 8
# repetitions x 150 trials x 400 moves in the paper layout (1,024 sets per agent); a search that is
# stopped resumes where it stopped when the same command runs again.
set -euo pipefail
cd "$(dirname "$0")/.."
step=${1:?usage: controller_study.sh search|analyse URL}
url=${2:?usage: controller_study.sh search|analyse URL}
logs=results/controller_study
mkdir -p "$logs"

case "$step" in
search)
    # ZL on two workers (8 rounds each), Q-4 and Q-32 on one each (16 rounds): the same budget.
    for seed in 11 12; do
        nohup python fitting/search.py --kind zl --storage "$url" --rounds 8 --seed "$seed" \
            --no-progress > "$logs/zl_$seed.log" 2>&1 &
    done
    nohup python fitting/search.py --kind q4 --storage "$url" --rounds 16 --seed 13 \
        --no-progress > "$logs/q4.log" 2>&1 &
    nohup python fitting/search.py --kind q32 --storage "$url" --rounds 16 --seed 14 \
        --no-progress > "$logs/q32.log" 2>&1 &
    echo "4 workers started; logs in $logs/; wait for them (jobs, or tail -f the logs)"
    ;;
analyse)
    params=experiments/params
    for kind in zl q4 q32; do
        python fitting/search.py --kind "$kind" --storage "$url" --rounds 0 --export-top 5 \
            --out "$params"
    done
    python experiments/ablate.py --zl-params "$params/zl_tuned_paper_1.json" \
        --q-params "$params/q4_tuned_paper_1.json" --out docs/results/ablation
    cp docs/results/ablation/zl_minimal_paper.json "$params/" 2>/dev/null || true
    python experiments/validate.py --params "$params"/*_tuned_paper_*.json \
        $(ls "$params"/zl_minimal_paper.json 2>/dev/null) \
        --external docs/results/dqn_paper docs/results/dqn_open --out docs/results/validation
    python experiments/why.py --zl-params "$params/zl_tuned_paper_1.json" \
        $(ls "$params"/zl_minimal_paper.json 2>/dev/null) --out docs/results/why
    ;;
*)
    echo "controller_study.sh: unknown step '$step'; expected search or analyse" >&2
    exit 2
    ;;
esac
