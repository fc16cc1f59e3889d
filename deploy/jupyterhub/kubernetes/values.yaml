# Zero to JupyterHub (Helm chart "jupyterhub", 4.x) values for one butterfly-edu class.
#     helm upgrade --install butterfly-edu jupyterhub/jupyterhub --values values.yaml --namespace butterfly-edu
# NOT RUN: no Kubernetes cluster, Helm or chart here, and the chart's values schema is not on a
# registry this project reaches; tests/test_hub.py only checks that this is valid YAML with the
# settings below. Each setting names its one-machine twin (jupyterhub_config.py / setup_hub.py).
# Replace everything marked CHANGE.

hub:
  config:
    JupyterHub:
      # one machine: PAM against local users; here the university's login (CHANGE)
      authenticator_class: generic-oauth
    Authenticator:
      # one machine: the roster; here the same names (CHANGE), in the same two groups below
      allowed_users: [teacher, ada, bob, cyd]
      manage_groups: false
  loadRoles:
    # one machine: load_roles "instructor": the admin page and the students' servers, nothing more
    instructor:
      groups: [instructors]
      scopes: [self, admin-ui, "list:users", "read:users", "read:groups", "servers!group=students"]
  extraConfig:
    10-groups: |
      # one machine: load_groups from the roster (CHANGE: the same names as allowed_users)
      c.JupyterHub.load_groups = {"instructors": {"users": ["teacher"]},
                                  "students": {"users": ["ada", "bob", "cyd"]}}
    20-course-identity: |
      # Every pod would run as uid 1000: nbgrader's exchange then cannot keep students apart.
      # One machine: real users. Here: a fixed uid per user (stable while the roster is), the
      # instructors' gid as a supplementary group, and formgrader for instructors only
      # (the image switches it off for everyone; instructor-config switches it back on).
      import hashlib
      INSTRUCTORS_GID = 2000
      def course_identity(spawner):
          name = spawner.user.name
          spawner.uid = 10000 + int(hashlib.sha256(name.encode()).hexdigest(), 16) % 50000
          spawner.gid = 100
          spawner.fs_gid = 100
          groups = {g.name for g in spawner.user.groups}
          if "instructors" in groups:
              spawner.supplemental_gids = [INSTRUCTORS_GID]
              spawner.environment["JUPYTER_CONFIG_PATH"] = "/opt/butterfly-edu/instructor-config"
      c.KubeSpawner.pre_spawn_hook = course_identity

singleuser:
  image:
    # the Dockerfile beside this folder (CHANGE: your registry and tag)
    name: registry.example.org/butterfly-edu-singleuser
    tag: "CHANGE"
  cmd: jupyterhub-singleuser
  defaultUrl: /lab
  # one machine: --mem-limit / --cpu-limit, enforced by a cgroup per user
  memory:
    limit: 2G
    guarantee: 1G
  cpu:
    limit: 1
    guarantee: 0.5
  storage:
    # one machine: the user's home folder (mode 700)
    type: dynamic
    capacity: 2Gi
    homeMountPath: /home/jovyan
    # one machine: --exchange /srv/nbgrader/exchange; here a ReadWriteMany volume (NFS, CephFS,
    # Azure Files ...) shared by every pod, prepared once like setup_hub.py's ensure_exchange:
    # root 1777; butterfly-edu/{outbound,feedback} owned by the instructor's uid;
    # butterfly-edu/inbound mode 3733, group INSTRUCTORS_GID.
    extraVolumes:
      - name: nbgrader-exchange
        persistentVolumeClaim:
          claimName: nbgrader-exchange
    extraVolumeMounts:
      - name: nbgrader-exchange
        mountPath: /srv/nbgrader/exchange
  extraEnv:
    BUTTERFLY_EDU_COURSE_ENV: /opt/butterfly-edu/venv

# one machine: the idle-culler hub service (jupyterhub-idle-culler, --cull-idle seconds)
cull:
  enabled: true
  timeout: 3600
  every: 300
  users: false

# one machine: configurable-http-proxy from npm; here the chart's own proxy pod, with HTTPS
proxy:
  https:
    enabled: true
    hosts: [hub.example.org]     # CHANGE
    letsencrypt:
      contactEmail: it@example.org   # CHANGE

# Grading runs on a grading machine or an instructor's pod with enough CPUs, not in students' pods:
# see deploy/jupyterhub/README.md, "Grading capacity".
