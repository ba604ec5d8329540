# The retarget HTTP service. Build from the project root:
#   docker build -f docker/Dockerfile -t retarget .
#   docker run --rm -p 8000:8000 retarget
# Settings are RETARGET_* environment variables (service/settings.py), e.g.
#   docker run -e RETARGET_WORKERS=4 -e RETARGET_QUEUE_SIZE=8 -p 8000:8000 retarget
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH \
    OMP_NUM_THREADS=1 \
    OPENBLAS_NUM_THREADS=1 \
    MKL_NUM_THREADS=1 \
    NUMBA_CACHE_DIR=/tmp/numba-cache \
    RETARGET_NUMBA_SEED=/opt/retarget/numba-cache \
    RETARGET_STATIC_DIR=/opt/retarget/static

WORKDIR /src
COPY pyproject.toml README.md ./
COPY retarget ./retarget
COPY service ./service

# The README's install (see the Makefile's setup target): a virtual environment and
# pip install of the project, here without the dev extras and not editable.
RUN python3 -m venv /opt/venv \
    && /opt/venv/bin/python -m pip install --quiet . \
    && mkdir -p /opt/retarget \
    && cp -r service/static /opt/retarget/static \
    && rm -rf /src
WORKDIR /

# Compile the renderer's kernels now (from /, so the installed package is imported, whose
# paths the cache is keyed by), into the seed that docker/entrypoint.sh copies to the
# writable NUMBA_CACHE_DIR at start: containers run with a read-only root filesystem.
RUN NUMBA_CACHE_DIR=$RETARGET_NUMBA_SEED python -c "__import__('retarget.render').render.warm_up()" \
    && chmod -R a+rX $RETARGET_NUMBA_SEED
COPY docker/entrypoint.sh /opt/retarget/entrypoint.sh

RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin retarget
# numeric, so that Kubernetes' runAsNonRoot can check it (kubernetes.yaml: runAsUser)
USER 10001
WORKDIR /home/retarget

EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"]

ENTRYPOINT ["/opt/retarget/entrypoint.sh"]
CMD ["retarget", "serve", "--host", "0.0.0.0", "--port", "8000"]
