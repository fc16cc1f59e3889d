#!/usr/bin/env python3
"""Set up (and start) a JupyterHub for one butterfly-edu class on this machine.

Run as root from a clone of the repository, with the class roster::

    sudo python3 deploy/jupyterhub/setup_hub.py roster.csv                 # set up, start, print the URL
    sudo python3 deploy/jupyterhub/setup_hub.py roster.csv --no-start      # set up only
    sudo python3 deploy/jupyterhub/setup_hub.py roster.csv --set-passwords # PAM passwords for new users

The roster is a CSV file with the header ``username,role`` and one row per person; the role is
``instructor`` or ``student``. The first instructor owns the course files and the exchange.

Each step is safe to run again (a later run adds new roster users and keeps everything else):

1. the course environment in ``PREFIX/venv`` (``build-env.sh``: environment.txt, the course
   package, the ``butterfly-edu`` kernel, nbgrader's system-wide settings);
2. the proxy, ``configurable-http-proxy`` from the npm registry, in ``PREFIX/proxy`` (node and npm
   from Debian when missing);
3. the groups ``butterfly-instructors`` and ``butterfly-students`` and the roster's users (real
   local users, home folders mode 700); ``--set-passwords`` gives each user without a password a
   random one, written to ``PREFIX/state/initial-passwords.csv`` (root only);
4. the nbgrader exchange (``--exchange``): the root ``1777``; ``butterfly-edu/outbound`` and
   ``feedback`` owned by the first instructor; ``inbound`` mode ``3733`` and group
   ``butterfly-instructors``: students can drop submissions but not list, read or remove others';
5. the first instructor's course, ``~/butterfly-edu/{grader,exercises}`` (copied from this
   repository if missing, never overwritten); the hub gives instructors formgrader and
   create-assignment (``PREFIX/instructor-config``), students nbgrader's Assignment List only;
6. the lectures as a git repository for nbgitpuller (``PREFIX/material/butterfly-edu.git``, a new
   commit whenever the repository's lectures change; nbgitpuller merges it into each student's
   ``~/butterfly-edu`` and never overwrites their edits);
7. ``PREFIX/etc/jupyterhub_config.py`` and its ``hub-settings.json``; then the hub is started in the
   foreground (Ctrl-C or SIGTERM stops it with the proxy and every user's server), and the URL and
   the nbgitpuller link are printed once it answers.

Errors are one line naming what is wrong, exit code 1 (2 for a wrong command line).
"""
from __future__ import annotations

import argparse
import csv
import grp
import io
import json
import os
import pwd
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCE = HERE.parent.parent
PROXY_PACKAGE = "configurable-http-proxy@5.3.0"
COURSE_ID = "butterfly-edu"
INSTRUCTORS_GROUP = "butterfly-instructors"
STUDENTS_GROUP = "butterfly-students"
USERNAME = re.compile(r"[a-z][a-z0-9_-]{0,30}")
ROSTER_MAX_BYTES = 1 << 20
#: Course folders that hold an instructor's work or generated files: never copied from the repository.
NOT_COPIED = ("gradebook.db", "submitted", "autograded", "feedback", "grading", "downloaded", "__pycache__",
              ".ipynb_checkpoints", "*.pyc", "release")


class SetupError(Exception):
    """A problem the user can fix; its message is printed as one line."""


def say(message):
    print(f"[setup-hub] {message}", flush=True)


def run(command, **kwargs):
    """Run a command; a failure is a SetupError naming the command and its last output."""
    done = subprocess.run(command, capture_output=True, text=True, **kwargs)
    if done.returncode != 0:
        tail = (done.stderr.strip() or done.stdout.strip()).splitlines()[-1:] or ["no output"]
        raise SetupError(f"'{' '.join(map(str, command))}' failed with exit code {done.returncode}: {tail[0]}")
    return done


# -- roster --

def read_roster(path):
    """The roster as {username: role}, in file order; strict: any odd line is an error naming it.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "roster.csv"
    >>> _ = p.write_text("username,role\\nada,instructor\\nbob,student\\n")
    >>> read_roster(p)
    {'ada': 'instructor', 'bob': 'student'}
    """
    path = Path(path)
    if not path.is_file():
        raise SetupError(f"roster {path}: no such file")
    if path.stat().st_size > ROSTER_MAX_BYTES:
        raise SetupError(f"roster {path}: larger than {ROSTER_MAX_BYTES} bytes")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as error:
        raise SetupError(f"roster {path}: not UTF-8 text ({error.reason} at byte {error.start})") from None
    rows = list(csv.reader(io.StringIO(text)))
    if not rows or [cell.strip().lower() for cell in rows[0]] != ["username", "role"]:
        raise SetupError(f"roster {path} line 1: the header must be 'username,role'")
    users = {}
    for number, row in enumerate(rows[1:], start=2):
        if not any(cell.strip() for cell in row):
            continue
        if len(row) != 2:
            raise SetupError(f"roster {path} line {number}: {len(row)} fields, expected 2 (username,role)")
        name, role = row[0].strip(), row[1].strip().lower()
        if not USERNAME.fullmatch(name):
            raise SetupError(f"roster {path} line {number}: username {name!r} is not 1-31 characters of "
                             "a-z, 0-9, '_' or '-' starting with a letter")
        if role not in ("instructor", "student"):
            raise SetupError(f"roster {path} line {number}: role {role!r} is neither instructor nor student")
        if name in users:
            raise SetupError(f"roster {path} line {number}: {name} is listed twice")
        users[name] = role
    if "instructor" not in users.values():
        raise SetupError(f"roster {path}: no instructor (the first instructor owns the course)")
    return users


# -- steps --

def build_environment(prefix, exchange, log_path):
    say(f"course environment in {prefix}/venv (log: {log_path})")
    with open(log_path, "w") as log:
        done = subprocess.run(["bash", str(HERE / "build-env.sh"), str(SOURCE), str(prefix), str(exchange)],
                              stdout=log, stderr=subprocess.STDOUT, text=True)
    if done.returncode != 0:
        last = [line for line in Path(log_path).read_text().splitlines() if "error" in line.lower()][-1:]
        raise SetupError(f"building the course environment failed ({last[0] if last else 'see the log'}); "
                         f"log: {log_path}")
    # every user must be able to run it (its interpreter and packages readable by all)
    check = subprocess.run(["runuser", "-u", "nobody", "--", str(prefix / "venv" / "bin" / "python"), "-c",
                            "import butterfly_edu, butterfly_grading.autograde, nbgrader, jupyterhub, nbgitpuller, butterfly_edu_exchange"],
                           capture_output=True, text=True, cwd="/")
    if check.returncode != 0:
        last = (check.stderr.strip().splitlines() or ["no output"])[-1]
        raise SetupError(f"the course environment {prefix}/venv is not usable by other users: {last}")


def install_proxy(prefix):
    """configurable-http-proxy from the npm registry into PREFIX/proxy; node and npm from Debian if missing."""
    proxy = prefix / "proxy" / "node_modules" / ".bin" / "configurable-http-proxy"
    package = prefix / "proxy" / "node_modules" / "configurable-http-proxy" / "package.json"
    wanted = PROXY_PACKAGE.rsplit("@", 1)[1]
    if package.is_file() and json.loads(package.read_text()).get("version") == wanted and proxy.exists():
        return proxy
    if shutil.which("npm") is None or shutil.which("node") is None:
        if shutil.which("apt-get") is None:
            raise SetupError("node and npm are missing and there is no apt-get: install Node.js >= 18 and npm")
        say("installing node and npm (Debian packages)")
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        run(["apt-get", "update"], env=env)
        run(["apt-get", "install", "-y", "--no-install-recommends", "nodejs", "npm"], env=env)
    say(f"installing {PROXY_PACKAGE} (npm)")
    (prefix / "proxy").mkdir(parents=True, exist_ok=True)
    run(["npm", "install", "--prefix", str(prefix / "proxy"), "--no-audit", "--no-fund", "--omit=dev",
         "--loglevel=error", PROXY_PACKAGE])
    if not proxy.exists():
        raise SetupError(f"npm installed {PROXY_PACKAGE} but {proxy} is missing")
    run(["chmod", "-R", "a+rX,go-w", str(prefix / "proxy")])
    return proxy


def ensure_group(name):
    try:
        return grp.getgrnam(name).gr_gid
    except KeyError:
        run(["groupadd", name])
        return grp.getgrnam(name).gr_gid


def ensure_users(users):
    """Real local users for the roster, each in the group of their role; homes mode 700."""
    ensure_group(INSTRUCTORS_GROUP)
    ensure_group(STUDENTS_GROUP)
    for name, role in users.items():
        group = INSTRUCTORS_GROUP if role == "instructor" else STUDENTS_GROUP
        other = STUDENTS_GROUP if role == "instructor" else INSTRUCTORS_GROUP
        try:
            entry = pwd.getpwnam(name)
        except KeyError:
            run(["useradd", "--create-home", "--shell", "/bin/bash", "--groups", group, name])
            entry = pwd.getpwnam(name)
            say(f"created user {name} ({role})")
        else:
            if entry.pw_uid < 1000:
                raise SetupError(f"roster user {name} is the system account uid {entry.pw_uid}: refused")
            run(["usermod", "--append", "--groups", group, name])
        if name in grp.getgrnam(other).gr_mem:  # a role change in the roster
            run(["gpasswd", "--delete", name, other])
        os.chmod(entry.pw_dir, 0o700)


def set_missing_passwords(users, state):
    """A random password for each roster user who has none (PAM); written to a root-only CSV."""
    created = {}
    for name in users:
        status = run(["passwd", "--status", name]).stdout.split()
        if len(status) > 1 and status[1] == "P":
            continue
        created[name] = secrets.token_urlsafe(12)
    if created:
        run(["chpasswd"], input="".join(f"{n}:{p}\n" for n, p in created.items()))
        path = state / "initial-passwords.csv"
        old = path.read_text() if path.exists() else "username,password\n"
        with open(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600), "w") as handle:
            handle.write(old + "".join(f"{n},{p}\n" for n, p in created.items()))
        say(f"set passwords for {len(created)} users: {path}")


def ensure_exchange(exchange, owner):
    """nbgrader's exchange for the course, with the modes nbgrader expects and a private inbound."""
    entry = pwd.getpwnam(owner)
    instructors = grp.getgrnam(INSTRUCTORS_GROUP).gr_gid
    exchange.mkdir(parents=True, exist_ok=True)
    os.chown(exchange, 0, 0)
    os.chmod(exchange, 0o1777)  # nbgrader checks 777 (the sticky bit is allowed)
    course = exchange / COURSE_ID
    for path, mode in ((course, 0o755), (course / "outbound", 0o755), (course / "inbound", 0o3733),
                       (course / "feedback", 0o711)):
        path.mkdir(exist_ok=True)
        os.chown(path, entry.pw_uid, instructors)
        os.chmod(path, mode)


def copy_course(owner):
    """The first instructor's course (grader/ and exercises/), copied once, owned by them, private."""
    entry = pwd.getpwnam(owner)
    home = Path(entry.pw_dir)
    course = home / "butterfly-edu"
    for folder in ("grader", "exercises"):
        target = course / folder
        if not target.exists():
            shutil.copytree(SOURCE / folder, target, ignore=shutil.ignore_patterns(*NOT_COPIED))
            say(f"copied {folder}/ to {target}")
    run(["chown", "-R", f"{entry.pw_uid}:{entry.pw_gid}", str(course)])
    # private by its folder (and the home's 700); the files inside keep their modes, so that the
    # grading sandbox's unprivileged kernels can read the course files bound into it
    os.chmod(course, 0o700)
    return course


def publish_material(prefix):
    """The lectures as a bare git repository for nbgitpuller; a new commit when they changed."""
    repo = prefix / "material" / f"{COURSE_ID}.git"
    env = {**os.environ, "GIT_AUTHOR_NAME": "butterfly-edu", "GIT_AUTHOR_EMAIL": "course@localhost",
           "GIT_COMMITTER_NAME": "butterfly-edu", "GIT_COMMITTER_EMAIL": "course@localhost",
           "GIT_CONFIG_NOSYSTEM": "1", "HOME": str(prefix)}
    if not repo.exists():
        repo.parent.mkdir(parents=True, exist_ok=True)
        run(["git", "init", "--quiet", "--bare", "--initial-branch=main", str(repo)], env=env)
    with tempfile.TemporaryDirectory() as work:
        work = Path(work)
        run(["git", "init", "--quiet", "--initial-branch=main", str(work)], env=env)
        if _has_main(repo, env):
            run(["git", "-C", str(work), "pull", "--quiet", str(repo), "main"], env=env)
        target = work / "lectures"
        if target.exists():
            shutil.rmtree(target)
        shutil.copytree(SOURCE / "lectures", target,
                        ignore=shutil.ignore_patterns("__pycache__", ".ipynb_checkpoints", "_build.py"))
        run(["git", "-C", str(work), "add", "--all"], env=env)
        if run(["git", "-C", str(work), "status", "--porcelain"], env=env).stdout.strip():
            run(["git", "-C", str(work), "commit", "--quiet", "-m", "lectures from the course repository"], env=env)
            run(["git", "-C", str(work), "push", "--quiet", str(repo), "main"], env=env)
            say(f"published the lectures to {repo}")
    run(["chmod", "-R", "a+rX,go-w", str(prefix / "material")])
    # git refuses a repository owned by someone else ("dubious ownership") unless a protected
    # config says it is safe: the hub points its users' GIT_CONFIG_SYSTEM here (it includes /etc/gitconfig)
    (prefix / "etc").mkdir(exist_ok=True)
    (prefix / "etc" / "gitconfig").write_text(f"[include]\n\tpath = /etc/gitconfig\n[safe]\n\tdirectory = {repo}\n")
    os.chmod(prefix / "etc" / "gitconfig", 0o644)
    return repo


def _has_main(repo, env):
    return subprocess.run(["git", "--git-dir", str(repo), "rev-parse", "--verify", "--quiet", "main"], env=env,
                          capture_output=True).returncode == 0


def free_port():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def write_config(prefix, state, users, proxy, args):
    etc = prefix / "etc"
    etc.mkdir(exist_ok=True)
    shutil.copyfile(HERE / "jupyterhub_config.py", etc / "jupyterhub_config.py")
    for name in ("proxy_token", "dummy_password"):
        path = state / name
        if not path.exists():
            with open(os.open(path, os.O_WRONLY | os.O_CREAT, 0o600), "w") as handle:
                handle.write(secrets.token_hex(32))
    if args.dummy_password is not None:
        (state / "dummy_password").write_text(args.dummy_password)
    settings = {
        "prefix": str(prefix), "state": str(state), "ip": args.ip, "port": args.port,
        "hub_port": args.hub_port or free_port(), "proxy_api_port": args.proxy_api_port or free_port(),
        "proxy": str(proxy), "users": users, "authenticator": args.authenticator,
        "mem_limit": args.mem_limit, "cpu_limit": args.cpu_limit, "cull_idle_seconds": args.cull_idle,
    }
    (etc / "hub-settings.json").write_text(json.dumps(settings, indent=2) + "\n")
    return etc / "jupyterhub_config.py"


def wait_for_hub(url, hub, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if hub.poll() is not None:
            raise SetupError(f"the hub exited with code {hub.returncode} while starting (see its log above)")
        try:
            with urllib.request.urlopen(f"{url}/hub/api/", timeout=2) as response:
                if response.status == 200:
                    return
        except OSError:
            pass
        time.sleep(0.2)
    raise SetupError(f"the hub did not answer at {url} within {timeout} s")


def start_hub(prefix, state, config, args, material):
    host = "127.0.0.1" if args.ip in ("0.0.0.0", "") else args.ip
    url = f"http://{host}:{args.port}"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JUPYTER", "PYTHON"))}
    env["PATH"] = f"{prefix / 'venv' / 'bin'}:{env.get('PATH', '/usr/bin:/bin')}"
    started = time.monotonic()
    hub = subprocess.Popen([str(prefix / "venv" / "bin" / "jupyterhub"), "-f", str(config)], cwd=state, env=env)
    stopping = []

    def stop(signum, frame):
        stopping.append(signum)
        hub.send_signal(signal.SIGTERM)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        wait_for_hub(url, hub, args.start_timeout)
    except SetupError:
        if hub.poll() is None:
            hub.terminate()
            hub.wait(timeout=60)
        raise
    link = (f"{url}/hub/user-redirect/git-pull?" + urllib.parse.urlencode(
        {"repo": str(material), "branch": "main", "targetPath": COURSE_ID,
         "urlpath": f"lab/tree/{COURSE_ID}/lectures"}))
    say(f"the hub is up at {url} (start-up {time.monotonic() - started:.1f} s)")
    say(f"lectures for students (nbgitpuller link): {link}")
    say("stop it with Ctrl-C (or SIGTERM): the proxy and every user's server stop with it")
    code = hub.wait()
    return 0 if stopping else code


def parse_args(argv):
    parser = argparse.ArgumentParser(prog="setup_hub.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("roster", help="CSV file with the header 'username,role' (instructor or student)")
    parser.add_argument("--prefix", default="/opt/butterfly-edu", help="where the course environment, proxy, "
                        "configuration and hub state go (default /opt/butterfly-edu)")
    parser.add_argument("--exchange", default="/srv/nbgrader/exchange", help="nbgrader exchange root")
    parser.add_argument("--ip", default="0.0.0.0", help="address the hub listens on (default all)")
    parser.add_argument("--port", type=int, default=8000, help="port of the hub's public URL (default 8000)")
    parser.add_argument("--hub-port", type=int, default=0, help="the hub's internal port (default: a free one)")
    parser.add_argument("--proxy-api-port", type=int, default=0, help="the proxy's API port (default: a free one)")
    parser.add_argument("--authenticator", choices=("pam", "dummy"), default="pam",
                        help="pam (local passwords, default) or dummy (one shared password: tests only)")
    parser.add_argument("--dummy-password", help="the shared password of --authenticator dummy")
    parser.add_argument("--set-passwords", action="store_true",
                        help="give roster users without a password a random one (PREFIX/state/initial-passwords.csv)")
    parser.add_argument("--mem-limit", default="2G", help="memory per user server and its kernels (default 2G)")
    parser.add_argument("--cpu-limit", type=float, default=1.0, help="CPUs per user server (default 1)")
    parser.add_argument("--cull-idle", type=int, default=3600, help="stop servers idle this many seconds (3600)")
    parser.add_argument("--start-timeout", type=float, default=120, help="seconds to wait for the hub (120)")
    parser.add_argument("--no-start", action="store_true", help="set up only; print how to start the hub")
    return parser.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    try:
        if os.geteuid() != 0:
            raise SetupError("run as root: the hub creates users and starts each user's server as that user")
        if not (0 < args.port < 65536):
            raise SetupError(f"--port {args.port} is not a TCP port")
        prefix, exchange = Path(args.prefix), Path(args.exchange)
        if not prefix.is_absolute() or not exchange.is_absolute():
            raise SetupError("--prefix and --exchange must be absolute paths")
        users = read_roster(args.roster)
        started = time.monotonic()
        state = prefix / "state"
        state.mkdir(parents=True, exist_ok=True)
        os.chmod(prefix, 0o755)
        os.chmod(state, 0o700)
        build_environment(prefix, exchange, state / "build-env.log")
        proxy = install_proxy(prefix)
        ensure_users(users)
        if args.set_passwords:
            set_missing_passwords(users, state)
        owner = next(name for name, role in users.items() if role == "instructor")
        ensure_exchange(exchange, owner)
        course = copy_course(owner)
        material = publish_material(prefix)
        config = write_config(prefix, state, users, proxy, args)
        say(f"set-up done in {time.monotonic() - started:.1f} s: {len(users)} users, course {course}, "
            f"exchange {exchange}")
        if args.no_start:
            say(f"start the hub: {prefix / 'venv' / 'bin' / 'jupyterhub'} -f {config} (as root, cwd {state})")
            return 0
        return start_hub(prefix, state, config, args, material)
    except SetupError as error:
        print(f"setup-hub: error: {error}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
