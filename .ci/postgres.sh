#!/usr/bin/env bash
# PostgreSQL for the multi-machine test of fitting/tune.py (tests/test_tune.py::test_postgres_*).
#
#   bash .ci/postgres.sh install          # Debian's postgresql server (apt) + the Python driver (pip)
#   eval "$(bash .ci/postgres.sh start)"  # throwaway cluster on 127.0.0.1, prints
#                                         #   export ZLTORCH_TEST_POSTGRES_URL=postgresql://...
#   bash .ci/postgres.sh stop             # stop it and remove its folder
#
# `start` installs first if needed, and WIPES $ZLTORCH_PG_DIR first (a throwaway for tests: keep no
# study you need in it; experiments/controller_study.sh says what to use instead).  Only the export line goes to stdout; progress and errors go to
# stderr.  On failure it exits 1 and exports nothing, and the test then tries to start its own
# cluster, or skips with the reason.  The server runs as the 'postgres' user when run as root
# (postgres refuses to run as root), listens on 127.0.0.1 only, with trust authentication for the
# one database user 'tuner': a throwaway for tests, never a real server.
set -euo pipefail

PGDIR="${ZLTORCH_PG_DIR:-/tmp/zltorch-ci-pg}"
log() { echo "postgres.sh: $*" >&2; }

find_bin() {
    local d
    for d in /usr/lib/postgresql/*/bin; do
        [ -x "$d/initdb" ] && [ -x "$d/pg_ctl" ] && { echo "$d"; return 0; }
    done
    command -v initdb >/dev/null 2>&1 && { dirname "$(command -v initdb)"; return 0; }
    return 1
}

install() {
    if ! find_bin >/dev/null; then
        if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
            log "installing Debian's postgresql (apt-get)"
            apt-get update -qq >&2
            DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >&2
        else
            log "no PostgreSQL server and cannot apt-get install it (need root and apt-get)"
            return 1
        fi
    fi
    if ! python -c "import psycopg" 2>/dev/null && ! python -c "import psycopg2" 2>/dev/null; then
        log "installing the Python driver psycopg[binary] (pip)"
        python -m pip install -q "psycopg[binary]" >&2
    fi
}

as_pg() {   # run a command as the postgres user when we are root
    if [ "$(id -u)" = 0 ]; then
        runuser -u postgres -- "$@"
    else
        "$@"
    fi
}

start() {
    install
    local bin port
    bin="$(find_bin)"
    if [ "$(id -u)" = 0 ] && ! id postgres >/dev/null 2>&1; then
        log "running as root and there is no 'postgres' user to run the server as"
        return 1
    fi
    stop_quiet
    mkdir -p "$PGDIR"
    [ "$(id -u)" = 0 ] && chown postgres "$PGDIR"
    port="$(python -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
    # SQL_ASCII, as initdb makes it in the C locale: the storage must cope (zltorch/studies/storage.py)
    as_pg "$bin/initdb" -D "$PGDIR/data" -A trust -U tuner -E SQL_ASCII --locale=C \
        >"$PGDIR/../zltorch-ci-pg-initdb.log" 2>&1 \
        || { log "initdb failed: $(tail -3 "$PGDIR/../zltorch-ci-pg-initdb.log")"; return 1; }
    as_pg "$bin/pg_ctl" -D "$PGDIR/data" -l "$PGDIR/server.log" -w -t 30 \
        -o "-p $port -k $PGDIR -c listen_addresses=127.0.0.1 -c fsync=off" start >&2 \
        || { log "pg_ctl start failed: $(tail -5 "$PGDIR/server.log" 2>/dev/null)"; return 1; }
    as_pg "$bin/createdb" -h 127.0.0.1 -p "$port" -U tuner optuna >&2
    echo "$port" >"$PGDIR/port"
    log "PostgreSQL running on 127.0.0.1:$port (data in $PGDIR/data)"
    echo "export ZLTORCH_TEST_POSTGRES_URL=postgresql://tuner@127.0.0.1:$port/optuna"
}

stop_quiet() {
    local bin
    bin="$(find_bin 2>/dev/null)" || return 0
    if [ -d "$PGDIR/data" ]; then
        as_pg "$bin/pg_ctl" -D "$PGDIR/data" -m fast -w stop >/dev/null 2>&1 || true
    fi
    rm -rf "$PGDIR"
}

case "${1:-start}" in
    install) install ;;
    start) start ;;
    stop) stop_quiet; log "stopped" ;;
    *) echo "usage: $0 install|start|stop" >&2; exit 2 ;;
esac
