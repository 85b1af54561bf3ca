# gearwatch: multi-stage image. The build stage installs exactly as the README does (a virtual
# environment, `pip install '.[formats]'`); the runtime stage copies the environment and runs as a
# non-root user. Build from the repository root:  docker build -f docker/Dockerfile -t gearwatch .
FROM python:3.11-slim AS build
WORKDIR /src
RUN python -m venv /opt/gearwatch
COPY pyproject.toml README.md ./
COPY twin ./twin
COPY dsp ./dsp
COPY db ./db
COPY service ./service
# the extras to install: compose.scaled.yaml adds postgres (the PostgreSQL driver)
ARG EXTRAS=formats
RUN /opt/gearwatch/bin/python -m pip install --no-cache-dir --upgrade pip \
 && /opt/gearwatch/bin/python -m pip install --no-cache-dir ".[${EXTRAS}]"

FROM python:3.11-slim AS runtime
RUN apt-get update && apt-get install -y --no-install-recommends libsndfile1 \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --create-home --uid 10001 gearwatch \
 && mkdir -p /data /cache && chown gearwatch:gearwatch /data /cache
COPY --from=build /opt/gearwatch /opt/gearwatch
ENV PATH=/opt/gearwatch/bin:$PATH \
    GEARWATCH_DATA_DIR=/data \
    GEARWATCH_CACHE_DIR=/cache \
    NUMBA_CACHE_DIR=/cache/numba \
    PYTHONUNBUFFERED=1
USER gearwatch
VOLUME ["/data", "/cache"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
  CMD ["python", "-c", "import urllib.request, sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"]
ENTRYPOINT ["gearwatch"]
CMD ["serve", "--host", "0.0.0.0", "--port", "8000"]
