"""JupyterHub for one butterfly-edu class on one machine.

``setup_hub.py`` copies this file to ``PREFIX/etc/jupyterhub_config.py`` and writes the class's
settings beside it (``hub-settings.json``: addresses, users and their roles, paths, limits);
this file holds no class-specific value. Run by ``setup_hub.py`` as
``PREFIX/venv/bin/jupyterhub -f PREFIX/etc/jupyterhub_config.py`` (as root: the spawner starts each
user's server as that user).

What it sets up:

- groups ``instructors`` and ``students`` (from the roster); instructors may see the admin page
  and start or stop the students' servers, nothing more (no access to the servers themselves);
  their own servers also read ``PREFIX/instructor-config`` (formgrader and create-assignment on,
  the course in ``~/butterfly-edu/grader``); students keep the Assignment List only;
- authentication by PAM against the local users (``DummyAuthenticator`` with one shared password
  only for tests), restricted to the roster;
- each user's server is ``jupyterhub-singleuser`` of the course environment (``PREFIX/venv``: the
  ``butterfly-edu`` kernel, nbgrader with the shared exchange, nbgitpuller), started as that user
  by ``CourseSpawner``, a ``LocalProcessSpawner`` that enforces the memory and CPU limits with a
  cgroup per user (v2 or v1), or, without writable cgroups, a per-process address-space limit;
- the idle culler (``jupyterhub-idle-culler``) as a hub service with only the scopes it needs.

Examples
--------
Not imported: JupyterHub executes it with ``c`` defined::

    PREFIX/venv/bin/jupyterhub -f PREFIX/etc/jupyterhub_config.py
"""
import json
import os
import resource
from pathlib import Path

from jupyterhub.spawner import LocalProcessSpawner

c = get_config()  # noqa: F821 - provided by JupyterHub
SETTINGS = json.loads(Path(os.environ.get("BUTTERFLY_EDU_HUB_SETTINGS",
                                          Path(__file__).with_name("hub-settings.json"))).read_text())
VENV = Path(SETTINGS["prefix"]) / "venv"
STATE = Path(SETTINGS["state"])
CGROUP_NAME = "butterfly-edu"


def _bytes(text):
    """'2G' -> 2147483648 (K, M, G, T suffixes, powers of 1024), as JupyterHub's mem_limit."""
    units = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}
    text = str(text).strip().upper()
    return int(float(text[:-1]) * units[text[-1]]) if text[-1:] in units else int(text)


def cgroup_layout():
    """Where per-user cgroups can be made: ('v2', root), ('v1', {controller: root}) or (None, None)."""
    unified = Path("/sys/fs/cgroup")
    if (unified / "cgroup.controllers").exists():
        wanted = {"memory", "cpu"}
        if wanted <= set((unified / "cgroup.controllers").read_text().split()) and os.access(unified, os.W_OK):
            return "v2", unified / CGROUP_NAME
        return None, None
    roots = {name: unified / name / CGROUP_NAME for name in ("memory", "cpu")}
    if all(os.access(root.parent, os.W_OK) for root in roots.values()):
        return "v1", roots
    return None, None


class CourseSpawner(LocalProcessSpawner):
    """``LocalProcessSpawner`` that enforces ``mem_limit`` and ``cpu_limit`` (JupyterHub's own
    spawner only passes them on as environment variables).

    Each server goes into the cgroup ``butterfly-edu/<user>`` (memory: ``memory.max`` or
    ``memory.limit_in_bytes``; CPU: ``cpu.max`` or the CFS quota), so the server and all its kernels
    share the limit. Without writable cgroups the limit is an address-space limit per process
    (``RLIMIT_AS``), weaker: it bounds each kernel, not their sum; the hub's log says which.
    """

    def _cgroup_dirs(self):
        mode, roots = cgroup_layout()
        if mode == "v2":
            return mode, [roots / self.user.name]
        if mode == "v1":
            return mode, [roots["memory"] / self.user.name, roots["cpu"] / self.user.name]
        return None, []

    def _prepare_cgroups(self):
        mode, dirs = self._cgroup_dirs()
        memory = _bytes(self.mem_limit) if self.mem_limit else None
        cpu_quota = int(self.cpu_limit * 100_000) if self.cpu_limit else None
        if mode == "v2":
            parent = dirs[0].parent
            parent.mkdir(exist_ok=True)
            (parent / "cgroup.subtree_control").write_text("+memory +cpu")
            dirs[0].mkdir(exist_ok=True)
            (dirs[0] / "memory.max").write_text(str(memory) if memory else "max")
            (dirs[0] / "memory.swap.max").write_text("0")
            (dirs[0] / "cpu.max").write_text(f"{cpu_quota} 100000" if cpu_quota else "max 100000")
        elif mode == "v1":
            for folder in dirs:
                folder.mkdir(parents=True, exist_ok=True)
            (dirs[0] / "memory.limit_in_bytes").write_text(str(memory) if memory else "-1")
            (dirs[1] / "cpu.cfs_period_us").write_text("100000")
            (dirs[1] / "cpu.cfs_quota_us").write_text(str(cpu_quota) if cpu_quota else "-1")
        self.log.info("limits for %s: memory %s, cpu %s, enforced by %s", self.user.name, self.mem_limit,
                      self.cpu_limit, f"cgroup {mode}" if mode else "RLIMIT_AS per process (no writable cgroup)")
        return [folder / "cgroup.procs" for folder in dirs], memory

    def make_preexec_fn(self, name):
        drop_privileges = super().make_preexec_fn(name)
        procs, memory = self._prepare_cgroups()

        def preexec():  # in the child, as root, before it becomes the user
            for path in procs:
                with open(path, "w") as handle:
                    handle.write(str(os.getpid()))
            if not procs and memory:
                resource.setrlimit(resource.RLIMIT_AS, (memory, memory))
            drop_privileges()

        return preexec

    async def stop(self, now=False):
        await super().stop(now=now)
        for folder in self._cgroup_dirs()[1]:
            try:
                folder.rmdir()  # empty once the server and its kernels are gone
            except OSError:
                pass


# -- network: the proxy on the public address, the hub and the proxy's API on loopback --
c.JupyterHub.bind_url = f"http://{SETTINGS['ip']}:{SETTINGS['port']}"
c.JupyterHub.hub_bind_url = f"http://127.0.0.1:{SETTINGS['hub_port']}"
c.ConfigurableHTTPProxy.api_url = f"http://127.0.0.1:{SETTINGS['proxy_api_port']}"
c.ConfigurableHTTPProxy.command = [SETTINGS["proxy"]]
c.ConfigurableHTTPProxy.pid_file = str(STATE / "proxy.pid")
c.ConfigurableHTTPProxy.auth_token = (STATE / "proxy_token").read_text().strip()
c.JupyterHub.cleanup_servers = True  # stopping the hub stops every user's server
c.JupyterHub.cleanup_proxy = True
c.JupyterHub.db_url = f"sqlite:///{STATE / 'jupyterhub.sqlite'}"
c.JupyterHub.cookie_secret_file = str(STATE / "jupyterhub_cookie_secret")
c.JupyterHub.pid_file = str(STATE / "jupyterhub.pid")

# -- who may log in --
instructors = sorted(name for name, role in SETTINGS["users"].items() if role == "instructor")
students = sorted(name for name, role in SETTINGS["users"].items() if role == "student")
if SETTINGS["authenticator"] == "pam":
    c.JupyterHub.authenticator_class = "pam"
    c.PAMAuthenticator.open_sessions = False
else:  # tests only: one shared password, still limited to the roster's real users
    c.JupyterHub.authenticator_class = "dummy"
    c.DummyAuthenticator.password = (STATE / "dummy_password").read_text().strip()
c.Authenticator.allowed_users = set(instructors + students)
c.Authenticator.manage_groups = False
c.JupyterHub.load_groups = {"instructors": {"users": instructors}, "students": {"users": students}}
c.JupyterHub.load_roles = [
    {"name": "instructor", "groups": ["instructors"],
     "scopes": ["self", "admin-ui", "list:users", "read:users", "read:groups", "servers!group=students"]},
    {"name": "idle-culler", "services": ["idle-culler"],
     "scopes": ["list:users", "read:users:activity", "read:servers", "delete:servers"]},
]

# -- each user's server: the course environment, limits, idle culling --
c.JupyterHub.spawner_class = CourseSpawner
c.Spawner.cmd = [str(VENV / "bin" / "jupyterhub-singleuser")]
c.Spawner.default_url = "/lab"
c.Spawner.notebook_dir = "~"
c.Spawner.mem_limit = SETTINGS["mem_limit"]
c.Spawner.cpu_limit = float(SETTINGS["cpu_limit"])
c.Spawner.start_timeout = 120
c.Spawner.http_timeout = 120
c.Spawner.environment = {
    "PATH": f"{VENV / 'bin'}:/usr/local/bin:/usr/bin:/bin",
    "BUTTERFLY_EDU_COURSE_ENV": str(VENV),
    # marks the course's lecture repository (owned by root) safe for git, for nbgitpuller (setup_hub.py)
    "GIT_CONFIG_SYSTEM": str(Path(SETTINGS["prefix"]) / "etc" / "gitconfig"),
}


def instructors_settings(spawner):
    """Formgrader and the course for instructors: their servers also read PREFIX/instructor-config."""
    if any(group.name == "instructors" for group in spawner.user.groups):
        spawner.environment = {**spawner.environment,
                               "JUPYTER_CONFIG_PATH": str(Path(SETTINGS["prefix"]) / "instructor-config")}


c.Spawner.pre_spawn_hook = instructors_settings
c.JupyterHub.services = [{
    "name": "idle-culler",
    "command": [str(VENV / "bin" / "python"), "-m", "jupyterhub_idle_culler",
                f"--timeout={int(SETTINGS['cull_idle_seconds'])}", "--cull-every=60"],
}]
