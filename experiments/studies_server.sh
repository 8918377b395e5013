#!/usr/bin/env bash
# The PostgreSQL server that keeps the long controller searches (issue 22): NOT the test suite's
# throwaway of .ci/postgres.sh (its `start` wipes its folder). This one never deletes anything.
#
#   bash experiments/studies_server.sh start    # create the cluster once, then start it; prints the URL
#   bash experiments/studies_server.sh status   # running or not, and the URL
#   bash experiments/studies_server.sh stop     # stop it (the data stay)
#   bash experiments/studies_server.sh url      # the storage URL only
#
# Data: $ZLTORCH_STUDIES_PG (default /root/zltorch-pg), outside the repository and /tmp; port
# $ZLTORCH_STUDIES_PORT (default 5433), 127.0.0.1 only, trust authentication for the one database
# user 'tuner', database 'zlstudies', fsync on. The server runs as the 'postgres' user when run as
# root (postgres refuses root); a data folder under /root needs /root to be traversable by it
# (`start` sets /root to 711, traverse only, when it is 700, and says so).
set -euo pipefail

DIR="${ZLTORCH_STUDIES_PG:-/root/zltorch-pg}"
PORT="${ZLTORCH_STUDIES_PORT:-5433}"
DB=zlstudies
URL="postgresql://tuner@127.0.0.1:$PORT/$DB"
log() { echo "studies_server.sh: $*" >&2; }

find_bin() {
    local d
    for d in /usr/lib/postgresql/*/bin; do
        [ -x "$d/initdb" ] && [ -x "$d/pg_ctl" ] && { echo "$d"; return 0; }
    done
    command -v initdb >/dev/null 2>&1 && { dirname "$(command -v initdb)"; return 0; }
    log "no PostgreSQL server found (bash .ci/postgres.sh install installs Debian's)"
    return 1
}

as_pg() {
    if [ "$(id -u)" = 0 ]; then runuser -u postgres -- "$@"; else "$@"; fi
}

running() { as_pg "$(find_bin)/pg_ctl" -D "$DIR/data" status >/dev/null 2>&1; }

start() {
    local bin
    bin="$(find_bin)"
    if [ "$(id -u)" = 0 ]; then
        case "$DIR" in
        /root/*)
            if [ "$(stat -c %a /root)" = 700 ]; then
                chmod 711 /root
                log "set /root to 711 (traverse only) so that the postgres user reaches $DIR"
            fi ;;
        esac
    fi
    if [ ! -d "$DIR/data" ]; then
        if [ -e "$DIR" ] && [ -n "$(ls -A "$DIR" 2>/dev/null)" ]; then
            log "$DIR exists and is not empty but has no data/ folder: not touching it"
            return 1
        fi
        mkdir -p "$DIR"
        [ "$(id -u)" = 0 ] && chown postgres "$DIR"
        as_pg "$bin/initdb" -D "$DIR/data" -A trust -U tuner -E UTF8 --locale=C \
            >"$DIR/initdb.log" 2>&1 || { log "initdb failed: $(tail -3 "$DIR/initdb.log")"; return 1; }
        log "created the cluster in $DIR/data"
    fi
    if running; then
        log "already running on 127.0.0.1:$PORT"
    else
        as_pg "$bin/pg_ctl" -D "$DIR/data" -l "$DIR/server.log" -w -t 60 \
            -o "-p $PORT -k $DIR -c listen_addresses=127.0.0.1" start >&2 \
            || { log "pg_ctl start failed: $(tail -5 "$DIR/server.log" 2>/dev/null)"; return 1; }
    fi
    if ! as_pg "$bin/psql" -h 127.0.0.1 -p "$PORT" -U tuner -d postgres -tAc \
            "SELECT 1 FROM pg_database WHERE datname='$DB'" | grep -q 1; then
        as_pg "$bin/createdb" -h 127.0.0.1 -p "$PORT" -U tuner "$DB" >&2
        log "created database $DB"
    fi
    echo "$URL"
}

case "${1:-status}" in
start) start ;;
stop)
    if running; then as_pg "$(find_bin)/pg_ctl" -D "$DIR/data" -m fast -w stop >&2; fi
    log "stopped (data kept in $DIR/data)" ;;
status)
    if [ -d "$DIR/data" ] && running; then log "running: $URL"; else log "not running"; exit 3; fi ;;
url) echo "$URL" ;;
*) echo "usage: $0 start|stop|status|url" >&2; exit 2 ;;
esac
