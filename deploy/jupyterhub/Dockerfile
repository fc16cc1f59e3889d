# The single-user image of the course for Zero to JupyterHub (kubernetes/values.yaml).
# Build from the repository root:
#     docker build -f deploy/jupyterhub/Dockerfile -t butterfly-edu-singleuser:VERSION .
# The course environment is made by build-env.sh, the same script the one-machine hub runs
# (and tests/test_hub.py with it): environment.txt, the course package, the butterfly-edu kernel,
# nbgrader's settings (exchange at /srv/nbgrader/exchange, atomic submit, owner-checked collect),
# formgrader off for everyone and on for instructors through /opt/butterfly-edu/instructor-config.
FROM python:3.11-slim-bookworm

ENV DEBIAN_FRONTEND=noninteractive
# git for nbgitpuller; libnss-wrapper gives a pod's per-user uid a name (see entrypoint.sh)
RUN apt-get update \
 && apt-get install -y --no-install-recommends git tini libnss-wrapper \
 && rm -rf /var/lib/apt/lists/*

COPY environment.txt pyproject.toml README.md /src/
COPY butterfly_edu /src/butterfly_edu
COPY butterfly_grading /src/butterfly_grading
COPY deploy/jupyterhub /src/deploy/jupyterhub
RUN bash /src/deploy/jupyterhub/build-env.sh /src /opt/butterfly-edu /srv/nbgrader/exchange \
 && install -m 755 /src/deploy/jupyterhub/kubernetes/entrypoint.sh /usr/local/bin/butterfly-edu-entrypoint \
 && rm -rf /src /root/.cache/pip

ENV PATH=/opt/butterfly-edu/venv/bin:$PATH
RUN useradd --create-home --uid 1000 --shell /bin/bash jovyan
USER 1000
WORKDIR /home/jovyan
EXPOSE 8888
ENTRYPOINT ["tini", "--", "butterfly-edu-entrypoint"]
CMD ["jupyterhub-singleuser"]
