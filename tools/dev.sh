#!/usr/bin/env bash
# Single entry point for development, tests and CI.
#
#   bash tools/dev.sh setup            install everything into .venv (idempotent; fast no-op when done)
#   bash tools/dev.sh test [ARGS...]   ruff check, then python -m pytest -q tests ARGS... (only the
#                                       test paths in ARGS when it names some)
#   bash tools/dev.sh race [ARGS...]   run a race: python -m fe_strategy_ros.cli race ARGS...
#   bash tools/dev.sh run CMD [ARGS...]  run any command inside the project environment
#   eval "$(bash tools/dev.sh shell-env)"  export the project environment into this shell
#
# Every subcommand runs setup first. Setup is skipped when .venv/.setup-stamp holds the hash of the
# setup inputs (tools/requirements*.txt, msg_defs/, setup.py, package.xml, this script, the
# names of the files in config/).
# Progress messages go to stderr; each setup step's full output goes to build/setup-logs/.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$REPO/.venv"
STAMP="$VENV/.setup-stamp"
BUILD="$REPO/build"
LOGS="$BUILD/setup-logs"
MSG_BUILD="$BUILD/msg_defs"
# Paths of the wheel-build host baked into the rosidl_generator_py CMake exports (see notes).
BAD_PY_INCLUDE="/opt/python/cp311-cp311/include/python3.11"
BAD_NP_INCLUDE="/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"

say() { printf '==> %s\n' "$*" >&2; }
die() { printf 'ERROR: %s\n' "$*" >&2; exit 1; }

usage() {
    sed -n '2,9p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//' >&2
}

# Hash of everything that decides what setup produces.
inputs_hash() {
    local files
    files="$(cd "$REPO" && {
        find tools -maxdepth 1 -type f -name 'requirements*.txt'
        find msg_defs -type f
        printf '%s\n' setup.py setup.cfg package.xml tools/dev.sh tools/link_data_files.py
    } | LC_ALL=C sort)"
    # config/ names only (they are linked into .venv/share; contents are read in place).
    (cd "$REPO" && {
        printf '%s\n' "$files" | tr '\n' '\0' | xargs -0 sha256sum
        find config -type f 2>/dev/null | LC_ALL=C sort
    } | sha256sum | cut -d' ' -f1)
}

setup_is_current() {
    [[ -x "$VENV/bin/python" && -f "$STAMP" ]] && [[ "$(cat "$STAMP")" == "$(inputs_hash)" ]]
}

# run_step NAME COMMAND...: run COMMAND with its output in build/setup-logs/NAME.log; on failure
# show the end of the log and where it is, then stop.
run_step() {
    local name="$1" log="$LOGS/$1.log" start=$SECONDS rc=0
    shift
    "$@" >"$log" 2>&1 || rc=$?
    if ((rc != 0)); then
        printf '\nERROR: setup step "%s" failed (exit %d). Last lines of its log:\n' "$name" "$rc" >&2
        tail -n 40 "$log" | sed 's/^/    /' >&2
        printf 'Full log: %s\n' "$log" >&2
        exit "$rc"
    fi
    printf '    done in %ds (log: %s)\n' "$((SECONDS - start))" "${log#"$REPO"/}" >&2
}

venv_env() {
    export VIRTUAL_ENV="$VENV"
    export PATH="$VENV/bin:$PATH"
    export AMENT_PREFIX_PATH="$VENV"
    unset PYTHONHOME
}

# Rewrite the wheel-build host's include paths in the exported CMake targets (idempotent).
fix_cmake_exports() {
    local py_inc np_inc files n=0 f
    py_inc="$("$VENV/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['include'])")"
    np_inc="$("$VENV/bin/python" -c "import numpy; print(numpy.get_include())")"
    [[ -d "$py_inc" ]] || { echo "Python include folder missing: $py_inc"; return 1; }
    [[ -d "$np_inc" ]] || { echo "numpy include folder missing: $np_inc"; return 1; }
    files="$(find "$VENV" -type f -path '*/share/*/cmake/export_*__rosidl_generator_pyExport.cmake')"
    [[ -n "$files" ]] || { echo "no export_*__rosidl_generator_pyExport.cmake found in $VENV"; return 1; }
    while IFS= read -r f; do
        if grep -q -F -e "$BAD_PY_INCLUDE" -e "$BAD_NP_INCLUDE" "$f"; then
            sed -i -e "s|$BAD_PY_INCLUDE|$py_inc|g" -e "s|$BAD_NP_INCLUDE|$np_inc|g" "$f" || return 1
            n=$((n + 1))
        fi
        echo "$f"
    done <<<"$files"
    echo "Python include: $py_inc"
    echo "numpy include:  $np_inc"
    echo "rewrote $n of $(wc -l <<<"$files") files"
    if grep -l -F '/opt/python/' $files; then
        echo "files above still name /opt/python/"
        return 1
    fi
}

cmake_configure() {
    # A cache made from another source folder (repo copied or moved) cannot be reused.
    if [[ -f "$MSG_BUILD/CMakeCache.txt" ]] &&
        ! grep -q -x -F "CMAKE_HOME_DIRECTORY:INTERNAL=$REPO/msg_defs" "$MSG_BUILD/CMakeCache.txt"; then
        echo "removing stale $MSG_BUILD (made from another source folder)"
        rm -rf "$MSG_BUILD"
    fi
    cmake -S "$REPO/msg_defs" -B "$MSG_BUILD" \
        -DCMAKE_PREFIX_PATH="$VENV" \
        -DCMAKE_INSTALL_PREFIX="$VENV" \
        -DPython3_EXECUTABLE="$VENV/bin/python" \
        -DBUILD_TESTING=OFF
}

do_setup() {
    local t0=$SECONDS req reqs=()
    mkdir -p "$LOGS"
    command -v python3 >/dev/null || die "python3 not found"
    command -v cmake >/dev/null || die "cmake not found (needed to build msg_defs/)"

    if [[ ! -x "$VENV/bin/python" ]] || ! "$VENV/bin/python" -c '' 2>/dev/null; then
        say "[setup 1/6] creating virtual environment .venv ($(python3 -V 2>&1))"
        rm -rf "$VENV"
        run_step 1-venv python3 -m venv "$VENV"
    else
        say "[setup 1/6] virtual environment .venv exists"
    fi
    rm -f "$STAMP"
    venv_env

    for req in "$REPO"/tools/requirements*.txt; do reqs+=(-r "$req"); done
    say "[setup 2/6] pip install ${reqs[*]//"$REPO"\//} (ROS 2 Jazzy wheels, numpy, mcap, ...)"
    run_step 2-pip "$VENV/bin/python" -m pip install --progress-bar off "${reqs[@]}"

    say "[setup 3/6] repairing include paths in the wheels' rosidl_generator_py CMake exports"
    run_step 3-fix-cmake fix_cmake_exports

    say "[setup 4/6] cmake configure msg_defs/ (fe_strategy_msgs) in build/msg_defs"
    run_step 4-cmake-configure cmake_configure
    say "[setup 5/6] building and installing fe_strategy_msgs into .venv (make -j2)"
    run_step 5a-cmake-build cmake --build "$MSG_BUILD" -j2
    run_step 5b-cmake-install cmake --install "$MSG_BUILD"

    say "[setup 6/6] pip install -e . (fe_strategy_ros, editable) and link its data_files"
    run_step 6a-pip-editable "$VENV/bin/python" -m pip install --progress-bar off \
        --no-build-isolation -e "$REPO"
    # The editable install skips data_files (pypa/setuptools#3399): link them into .venv/share.
    run_step 6b-data-files "$VENV/bin/python" "$REPO/tools/link_data_files.py" "$REPO" "$VENV"

    "$VENV/bin/python" -c 'import rclpy, fe_strategy_msgs.msg' 2>"$LOGS/check.log" ||
        die "setup finished but 'import rclpy, fe_strategy_msgs.msg' fails; see $LOGS/check.log"
    inputs_hash >"$STAMP"
    say "setup complete in $((SECONDS - t0))s"
}

ensure_setup() {
    setup_is_current && return 0
    mkdir -p "$BUILD"
    # One setup at a time per checkout (several shells may start at once).
    exec 9>"$BUILD/.setup.lock"
    if ! flock -n 9; then
        say "waiting for another setup of this checkout to finish"
        flock -w 1800 9 || die "timed out waiting for $BUILD/.setup.lock"
    fi
    setup_is_current || do_setup
    exec 9>&-
}

# Environment for every node, test and CI run (see shared notes on DDS discovery). A user's own
# ROS_* settings are kept; unset, discovery stays on loopback. The domain id is not chosen here:
# the test run takes one per process (tests/conftest.py) and `race` claims a free one
# (fe_strategy_ros.nodes.rosenv), so there is one allocator.
ros_env() {
    venv_env
    export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
    export ROS_LOG_DIR
    ROS_LOG_DIR="$(mktemp -d "${TMPDIR:-/tmp}/fe_strategy_ros_log.XXXXXX")"
    export PYTHONUNBUFFERED=1
}

# Run a command in the environment; remove the ROS log folder afterwards unless KEEP_ROS_LOGS=1.
run_in_env() {
    local rc=0
    ros_env
    "$@" || rc=$?
    if [[ "${KEEP_ROS_LOGS:-0}" == 1 ]]; then
        say "ROS logs kept in $ROS_LOG_DIR"
    else
        rm -rf "$ROS_LOG_DIR"
    fi
    return "$rc"
}

run_tests() {
    local rc=0
    cd "$REPO"
    say "ruff check (ruff.toml)"
    if ! ruff check .; then
        printf "ERROR: ruff check failed (try 'bash tools/dev.sh run ruff check --fix .')\n" >&2
        return 1
    fi
    # the whole suite, or only the test paths given (tests/test_x.py[::name])
    local targets=(tests) a
    for a in "$@"; do
        if [[ "$a" == tests/* || ( "$a" != -* && -e "$a" ) ]]; then targets=(); fi
    done
    say "python -m pytest -q ${targets[*]} $* (ROS_DOMAIN_ID ${ROS_DOMAIN_ID:-per test run, tests/conftest.py})"
    python -m pytest -q "${targets[@]}" "$@" || rc=$?
    # Free Fast DDS shared-memory segments left by processes that were killed.
    fastdds shm clean >/dev/null 2>&1 || true
    return "$rc"
}

main() {
    local cmd="${1:-}"
    [[ $# -gt 0 ]] && shift
    case "$cmd" in
        setup)
            ensure_setup
            say "environment ready: $VENV"
            ;;
        test)
            ensure_setup
            run_in_env run_tests "$@"
            ;;
        race)
            ensure_setup
            cd "$REPO"
            run_in_env python -m fe_strategy_ros.cli race "$@"
            ;;
        run)
            [[ $# -gt 0 ]] || die "usage: bash tools/dev.sh run CMD [ARGS...]"
            ensure_setup
            run_in_env "$@"
            ;;
        shell-env)
            ensure_setup
            ros_env
            local v
            for v in VIRTUAL_ENV PATH AMENT_PREFIX_PATH ROS_AUTOMATIC_DISCOVERY_RANGE ROS_DOMAIN_ID \
                ROS_LOG_DIR PYTHONUNBUFFERED; do
                if [[ -n "${!v:-}" ]]; then printf 'export %s=%q\n' "$v" "${!v}"; fi
            done
            ;;
        -h | --help | help)
            usage
            ;;
        *)
            usage
            die "unknown subcommand '${cmd}'"
            ;;
    esac
}

main "$@"
