# One image for every process of the stack; the service's command picks the subcommand.
FROM python:3.11-slim
WORKDIR /app
ENV OPENBLAS_NUM_THREADS=1
COPY pyproject.toml README.md ./
COPY blimp ./blimp
COPY gcs ./gcs
COPY bridge ./bridge
COPY controllers ./controllers
COPY plant_emulator ./plant_emulator
COPY web ./web
RUN pip install --no-cache-dir .
ENTRYPOINT ["blimp"]
