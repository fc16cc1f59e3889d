#!/usr/bin/env bash
# The course environment every hub user runs in: the build steps of the single-user image
# (Dockerfile) and of the one-machine hub (setup_hub.py), in one script.
#
#   deploy/jupyterhub/build-env.sh SOURCE PREFIX [EXCHANGE]
#
# SOURCE    the repository (environment.txt, pyproject.toml, butterfly_edu/, butterfly_grading/, deploy/jupyterhub/)
# PREFIX    where the environment goes; PREFIX/venv is a Python venv with
#           - every pinned package of environment.txt, the course package installed from SOURCE
#             (not editable: SOURCE may be unreadable to the users, e.g. under /root);
#           - the Jupyter kernel "butterfly-edu" (in the venv, so every user of it sees it);
#           - nbgrader's system-wide settings (exchange root, course id, the atomic submit) in
#             PREFIX/venv/etc/jupyter, the configuration directory of everyone who runs this venv;
#           - formgrader, create-assignment and course-list switched off for everyone, and
#             PREFIX/instructor-config that switches them on (the hub adds it to the
#             instructors' JUPYTER_CONFIG_PATH).
# EXCHANGE  the nbgrader exchange root (default /srv/nbgrader/exchange)
#
# Everything under PREFIX is world-readable, nothing is world-writable. Safe to run again: the
# venv is made anew only when the interpreter or VENV_STEPS_VERSION changed; a changed
# environment.txt is pip-installed into the existing venv; the course package and the exchange
# module are reinstalled when they changed (sha256 stamps in PREFIX/venv/.*-stamp); the settings
# are always rewritten.
set -euo pipefail

die() { printf '[build-env] error: %s\n' "$*" >&2; exit 1; }
say() { printf '[build-env] %s\n' "$*" >&2; }

(( $# >= 2 && $# <= 3 )) || die "usage: build-env.sh SOURCE PREFIX [EXCHANGE]"
SOURCE="$(cd "$1" && pwd)" || die "no source folder $1"
PREFIX="$2"
EXCHANGE="${3:-/srv/nbgrader/exchange}"
PYTHON="${PYTHON:-python3}"
HERE="$SOURCE/deploy/jupyterhub"
VENV="$PREFIX/venv"
[[ -f "$SOURCE/environment.txt" ]] || die "$SOURCE/environment.txt is missing (SOURCE must be the repository)"
[[ "$PREFIX" == /* ]] || die "PREFIX must be an absolute path, got '$PREFIX'"
[[ "$EXCHANGE" == /* ]] || die "EXCHANGE must be an absolute path, got '$EXCHANGE'"
"$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 10))' || die "$PYTHON must be Python >= 3.10"

umask 022
mkdir -p "$PREFIX"
chmod 755 "$PREFIX"

# A venv only links to its interpreter: that interpreter must be usable by every user. One under
# /root (pyenv, mode 700) is not: then its installation is copied to PREFIX/python (without its
# site-packages) and the copy's library path is made relative with patchelf.
usable_by_all() {
    [[ $(id -u) -ne 0 ]] || ! command -v runuser >/dev/null \
        || runuser -u nobody -- "$1" -c 'import sys' >/dev/null 2>&1
}
python_bin="$("$PYTHON" -c 'import os, sys; print(os.path.realpath(sys.executable))')"
if ! usable_by_all "$python_bin"; then
    base="$("$PYTHON" -c 'import sys; print(sys.base_prefix)')"
    version="$("$PYTHON" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')"
    copy="$PREFIX/python"
    if [[ ! -x "$copy/bin/python$version" ]] || ! usable_by_all "$copy/bin/python$version" \
            || [[ "$("$copy/bin/python$version" -c 'import sys; print(sys.version)')" != "$("$PYTHON" -c 'import sys; print(sys.version)')" ]]; then
        say "$python_bin is not usable by other users: copying $base to $copy"
        rm -rf "$copy"
        mkdir -p "$copy"
        tar -C "$base" --exclude="./lib/python$version/site-packages/*" --exclude="./lib/python$version/test" \
            -cf - . | tar -C "$copy" -xf -
        if readelf -d "$copy/bin/python$version" 2>/dev/null | grep -q "RUNPATH.*$base"; then
            if ! command -v patchelf >/dev/null; then
                command -v apt-get >/dev/null || die "patchelf is missing (needed to relocate $base)"
                say "installing patchelf (Debian package)"
                DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends patchelf >/dev/null \
                    || { apt-get update >/dev/null && DEBIAN_FRONTEND=noninteractive \
                         apt-get install -y --no-install-recommends patchelf >/dev/null; } \
                    || die "apt-get install patchelf failed"
            fi
            patchelf --set-rpath '$ORIGIN/../lib' "$copy/bin/python$version"
        fi
        chmod -R a+rX,go-w "$copy"
        usable_by_all "$copy/bin/python$version" || die "the copy $copy of $base is not usable by other users"
    fi
    PYTHON="$copy/bin/python$version"
fi

# What the venv is built from: a change in any of these rebuilds it.
# Bump when the venv's build steps below change (edits elsewhere in this script do not rebuild it).
VENV_STEPS_VERSION=1
interpreter_stamp="$( { "$PYTHON" -c 'import sys; print(sys.executable, sys.version)'; echo "steps $VENV_STEPS_VERSION"; } \
        | sha256sum | cut -d' ' -f1)"
environment_stamp="$(sha256sum <"$SOURCE/environment.txt" | cut -d' ' -f1)"
package_stamp="$( { sha256sum "$SOURCE/pyproject.toml" "$HERE/nbgrader_exchange.py";
          (cd "$SOURCE" && find butterfly_edu butterfly_grading -name '*.py' -o -name '*.md' | LC_ALL=C sort | xargs sha256sum); } \
        | sha256sum | cut -d' ' -f1)"
pip_opts=(--disable-pip-version-check --no-input --progress-bar off)

install_environment() {
    # environment.txt ends with "-e ." (the repository, editable): here the course package is
    # installed as a copy (below), so the users never need to read SOURCE.
    local requirements
    requirements="$(mktemp)"
    grep -v -x -e '-e \.' "$SOURCE/environment.txt" >"$requirements"
    "$VENV/bin/python" -m pip install "${pip_opts[@]}" -r "$requirements" || die "pip install -r environment.txt failed"
    rm -f "$requirements"
    printf '%s\n' "$environment_stamp" >"$VENV/.environment-stamp"
}

if [[ -x "$VENV/bin/python" && "$(cat "$VENV/.interpreter-stamp" 2>/dev/null)" == "$interpreter_stamp" ]]; then
    if [[ "$(cat "$VENV/.environment-stamp" 2>/dev/null)" == "$environment_stamp" ]]; then
        say "the course environment in $VENV is up to date"
    else  # same interpreter: pip adds or changes only what environment.txt changed
        say "updating the course environment in $VENV (environment.txt changed)"
        install_environment
    fi
else
    say "building the course environment in $VENV"
    "$PYTHON" -m venv --clear "$VENV" || die "'$PYTHON -m venv' failed (Debian: apt-get install python3-venv)"
    install_environment
    "$VENV/bin/python" -m ipykernel install --sys-prefix --name butterfly-edu \
        --display-name "Python (butterfly-edu)" >/dev/null || die "installing the kernel spec failed"
    printf '%s\n' "$interpreter_stamp" >"$VENV/.interpreter-stamp"
    rm -f "$VENV/.package-stamp"
fi

# The course package (a copy, not editable) and the exchange module: reinstalled when they change
# (cheap: the rest of the venv stays).
if [[ ! -f "$VENV/.package-stamp" || "$(cat "$VENV/.package-stamp")" != "$package_stamp" ]]; then
    say "installing the course package from $SOURCE"
    # from a copy of the package's sources: pip builds in the source tree (build/), and SOURCE is
    # someone's working tree
    package_src="$(mktemp -d)"
    # butterfly_grading: the grading extra's package (its nbgrader is in environment.txt)
    cp -r "$SOURCE/pyproject.toml" "$SOURCE/README.md" "$SOURCE/butterfly_edu" "$SOURCE/butterfly_grading" "$package_src/"
    "$VENV/bin/python" -m pip install --disable-pip-version-check --no-input --progress-bar off --quiet \
        --no-deps --force-reinstall "$package_src" || die "installing the course package failed"
    rm -rf "$package_src"
    # nbgrader's exchange with atomic submissions and owner-checked collect (nbgrader_exchange.py)
    site="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
    install -m 644 "$HERE/nbgrader_exchange.py" "$site/butterfly_edu_exchange.py"
    "$VENV/bin/python" -m compileall -q "$site/butterfly_edu_exchange.py" "$site/butterfly_edu" "$site/butterfly_grading" >/dev/null || true
    printf '%s\n' "$package_stamp" >"$VENV/.package-stamp"
fi

# nbgrader's system-wide settings, for everyone who runs this venv
etc="$VENV/etc/jupyter"
mkdir -p "$etc/labconfig" "$etc/jupyter_server_config.d"
cat >"$etc/nbgrader_config.py" <<EOF
# Written by deploy/jupyterhub/build-env.sh: every hub user's nbgrader settings.
c = get_config()  # noqa: F821
c.Exchange.root = "$EXCHANGE"
c.CourseDirectory.course_id = "butterfly-edu"
# Submissions are written under a hidden temporary name, then renamed: a server killed mid-submit
# leaves nothing that collect would take. Files only the student and the instructors' group can read.
c.ExchangeFactory.submit = "butterfly_edu_exchange.AtomicExchangeSubmit"
# A submission not owned by the student it is named after is not collected.
c.ExchangeFactory.collect = "butterfly_edu_exchange.OwnerCheckedExchangeCollect"
EOF
# Students see the Assignment List only; instructors switch the rest on in ~/.jupyter.
cat >"$etc/jupyter_server_config.d/zz-butterfly-edu-nbgrader.json" <<'EOF'
{
  "ServerApp": {
    "jpserver_extensions": {
      "nbgrader.server_extensions.formgrader": false,
      "nbgrader.server_extensions.course_list": false,
      "nbgrader.server_extensions.assignment_list": true,
      "nbgrader.server_extensions.validate_assignment": true,
      "nbgitpuller": true
    }
  }
}
EOF
cat >"$etc/labconfig/page_config.json" <<'EOF'
{
  "disabledExtensions": {
    "@jupyter/nbgrader:formgrader": true,
    "@jupyter/nbgrader:create-assignment": true,
    "@jupyter/nbgrader:course-list": true
  }
}
EOF
# Instructors' settings, on top (the hub puts this folder on JUPYTER_CONFIG_PATH for the group
# instructors): formgrader, create-assignment and the course list back on, the course in
# ~/butterfly-edu/grader.
inst="$PREFIX/instructor-config"
mkdir -p "$inst/labconfig"
cat >"$inst/nbgrader_config.py" <<'EOF'
# Written by deploy/jupyterhub/build-env.sh: an instructor's course is ~/butterfly-edu/grader.
import os
c = get_config()  # noqa: F821
c.CourseDirectory.root = os.path.expanduser("~/butterfly-edu/grader")
EOF
cat >"$inst/jupyter_server_config.json" <<'EOF'
{
  "ServerApp": {
    "jpserver_extensions": {
      "nbgrader.server_extensions.formgrader": true,
      "nbgrader.server_extensions.course_list": true
    }
  }
}
EOF
cat >"$inst/labconfig/page_config.json" <<'EOF'
{
  "disabledExtensions": {
    "@jupyter/nbgrader:formgrader": false,
    "@jupyter/nbgrader:create-assignment": false,
    "@jupyter/nbgrader:course-list": false
  }
}
EOF
chmod -R a+rX,go-w "$PREFIX"
say "done: $VENV (kernel butterfly-edu, exchange $EXCHANGE)"
