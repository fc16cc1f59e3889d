#!/bin/sh
# Entry point of the single-user image. KubeSpawner runs each user's pod with that user's own uid
# (values.yaml's pre-spawn hook), which has no /etc/passwd entry in the image; nbgrader names a
# submission after the unix user, so give the uid the hub user's name with nss_wrapper.
set -eu
if ! getent passwd "$(id -u)" >/dev/null 2>&1; then
    name="${JUPYTERHUB_USER:?JUPYTERHUB_USER is not set}"
    dir="$(mktemp -d)"
    cp /etc/passwd "$dir/passwd"
    cp /etc/group "$dir/group"
    printf '%s:x:%s:%s::%s:/bin/bash\n' "$name" "$(id -u)" "$(id -g)" "${HOME:-/home/jovyan}" >>"$dir/passwd"
    export NSS_WRAPPER_PASSWD="$dir/passwd" NSS_WRAPPER_GROUP="$dir/group"
    export LD_PRELOAD=libnss_wrapper.so USER="$name" LOGNAME="$name"
fi
exec "$@"
