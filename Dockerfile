# One image for every process of the stack; the service's command picks the subcommand (docker-compose.yml).
# Layers, least often changed first: the dependencies (from pyproject.toml alone, so editing the code
# does not reinstall numpy, scipy, numba, zenoh...), then the code, then the compiled kernels.
FROM python:3.11-slim
ENV OPENBLAS_NUM_THREADS=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONUNBUFFERED=1 \
    NUMBA_CACHE_DIR=/opt/numba-cache
WORKDIR /app

# 1. dependencies only: the [project] dependencies of pyproject.toml, without the project itself
COPY pyproject.toml ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
        > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt && rm /tmp/requirements.txt

# 2. the code: every package of [tool.setuptools.packages.find] (tests/test_compose.py checks the list)
COPY README.md ./
COPY blimp ./blimp
COPY controllers ./controllers
COPY plant_emulator ./plant_emulator
COPY bridge ./bridge
COPY gcs ./gcs
COPY web ./web
COPY stack ./stack
COPY studies ./studies
COPY commands ./commands
# the project without its dependencies (layer 1 has them); then one copy of the code: the installed one
RUN pip install --no-deps . && cd / && rm -rf /app
WORKDIR /

# 3. the user the processes run as (compose may pick another uid: BLIMP_USER), and the compiled kernels:
# 'blimp warm' compiles what the emulator and the ground station compile on their first run into
# NUMBA_CACHE_DIR, so a container starts without compiling. numba keys the cache by CPU: on another CPU
# it compiles once more and adds to the cache, which is therefore writable by any uid.
RUN useradd --system --uid 10001 --user-group --home-dir /nonexistent --shell /usr/sbin/nologin blimp \
    && usermod -a -G dialout blimp \
    && mkdir -p "$NUMBA_CACHE_DIR" && blimp warm && chmod -R a+rwX "$NUMBA_CACHE_DIR"
USER 10001:10001
ENTRYPOINT ["blimp"]
