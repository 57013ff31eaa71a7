# One image for every colloidnav service: `docker run IMAGE replay|learner|actor|evaluator ...`.
#
# Build arguments:
#   BASE_IMAGE     any Debian-like image with Python 3.11 (default: the official slim image)
#   TORCH          cpu (default; ~200 MB wheel) or cuda (PyPI's default build, for a GPU learner)
#   TORCH_VERSION  the torch release to install
#   TORCH_CPU_INDEX  PyTorch's CPU wheel index, searched beside pip's own (TORCH=cpu)
#   PIP_INDEX_URL, PIP_EXTRA_INDEX_URL  the index pip uses in the build, as for pip itself
#                  (empty: pip's default); docker-compose.yml passes the host's variables on
# A torch wheel placed in ./wheels/ is installed instead of downloading one (TORCH=cpu only).
# Without one, torch==TORCH_VERSION resolves to the CPU build where the CPU index answers
# (2.13.0+cpu sorts above the default index's 2.13.0); where it does not, pip warns and
# installs the default index's build, which on x86-64 Linux is the larger CUDA one.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ARG TORCH=cpu
ARG TORCH_VERSION=2.13.0
ARG TORCH_CPU_INDEX=https://download.pytorch.org/whl/cpu
# Empty values are ignored by pip, so unset means pip's default index.
ARG PIP_INDEX_URL=
ARG PIP_EXTRA_INDEX_URL=

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/colloidnav \
    PATH=/opt/colloidnav/bin:$PATH \
    NUMBA_CACHE_DIR=/tmp/numba-cache

# A virtual environment works on both the official image and Debian's own python3
# (whose system site-packages pip refuses to touch).
RUN python3 -m venv "$VIRTUAL_ENV"

# torch first, in its own layer: it is the largest download and changes least.
# The glob copies ./wheels/ when it exists and nothing else but pyproject.toml otherwise.
COPY pyproject.toml wheel[s] /tmp/wheels/
RUN set -eu; \
    case "$TORCH" in \
      cpu) \
        if ls /tmp/wheels/torch-"$TORCH_VERSION"*.whl >/dev/null 2>&1; then \
          pip install /tmp/wheels/torch-"$TORCH_VERSION"*.whl; \
        else \
          pip install "torch==$TORCH_VERSION" --extra-index-url "$TORCH_CPU_INDEX"; \
        fi ;; \
      cuda) pip install "torch==$TORCH_VERSION" ;; \
      *) echo "TORCH must be cpu or cuda, not '$TORCH'" >&2; exit 2 ;; \
    esac; \
    rm -rf /tmp/wheels

# The other dependencies, read from pyproject.toml, so that editing the code keeps this layer.
COPY pyproject.toml README.md /src/
RUN python -c "import tomllib; \
d = tomllib.load(open('/src/pyproject.toml', 'rb'))['project']['dependencies']; \
open('/tmp/requirements.txt', 'w').write('\n'.join(d))" \
    && pip install -r /tmp/requirements.txt && rm /tmp/requirements.txt

COPY colloidnav /src/colloidnav
COPY common /src/common
COPY services /src/services
RUN pip install --no-deps /src && rm -rf /src

# Unprivileged user; /data holds what the named volumes keep (they inherit this ownership).
RUN useradd --create-home --uid 1000 colloidnav \
    && mkdir -p /data/checkpoints /data/replay /data/run \
    && chown -R colloidnav:colloidnav /data
USER colloidnav
WORKDIR /data

EXPOSE 5555 5556 9100
ENTRYPOINT ["colloidnav"]
CMD ["--help"]
