# syntax=docker/dockerfile:1
# One image for every depthpose service (docker-compose.yml runs it once per service):
#   docker build -f deploy/Dockerfile -t depthpose .      (from the repository root)
#   docker run --rm depthpose service capture --help
#
# Stage "build" installs depthpose[server] (the services: the tracker and the HTTP server; all
# binary wheels) into a virtual
# environment; the final stage is the slim Python image plus that environment, run as an
# unprivileged user, with no compiler, no pip and no package lists.  The reference data is
# not in the image: it lives in the volume /data, which the entry point fills with
# `depthpose data fetch` at the first start when it is empty (set DEPTHPOSE_FETCH_DATA=0
# to mount a copy instead).  Caches (numba's compiled kernels, the pose database) go to the
# volume /cache so that a restarted container does not rebuild them.
ARG PYTHON_IMAGE=python:3.11-slim-bookworm

FROM ${PYTHON_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python -m venv /opt/depthpose
WORKDIR /src
COPY pyproject.toml README.md ./
COPY shared ./shared
COPY services ./services
# A regular (not editable) install: the final stage gets no source tree.  Then the installers
# leave the environment: nothing installs anything at run time.
RUN /opt/depthpose/bin/pip install '.[server]' \
 && /opt/depthpose/bin/pip uninstall --yes pip setuptools wheel

FROM ${PYTHON_IMAGE}
ARG UID=10001
# The base image's own pip, setuptools and wheel go too: the final stage installs nothing.
RUN python -m pip uninstall --yes --quiet pip setuptools wheel \
 && groupadd --system --gid "${UID}" depthpose \
 && useradd --system --uid "${UID}" --gid depthpose --home-dir /home/depthpose --create-home \
        --shell /usr/sbin/nologin depthpose \
 && mkdir -p /data /cache \
 && chown depthpose:depthpose /data /cache
COPY --from=build /opt/depthpose /opt/depthpose
COPY deploy/zenoh /etc/depthpose/zenoh
COPY deploy/docker-entrypoint.sh /usr/local/bin/depthpose-entrypoint
# One thread per BLAS/OpenMP/numba pool: each service is its own container, and pools sized
# to the host in every one of them would only contend for the same cores.
ENV PATH=/opt/depthpose/bin:$PATH \
    DEPTHPOSE_DATA=/data \
    DEPTHPOSE_CACHE=/cache \
    DEPTHPOSE_FETCH_DATA=1 \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 NUMBA_NUM_THREADS=1
VOLUME ["/data", "/cache"]
USER ${UID}:${UID}
WORKDIR /home/depthpose
# The gateway's HTTP port (`depthpose service gateway --host 0.0.0.0`).
EXPOSE 8000
ENTRYPOINT ["depthpose-entrypoint"]
CMD ["--help"]
