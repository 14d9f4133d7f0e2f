# vlm_gateway service. Build from the repository root: docker build -f services/vlm_gateway/Dockerfile .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_DISABLE_PIP_VERSION_CHECK=1

RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 curl \
    && rm -rf /var/lib/apt/lists/*
RUN useradd --create-home --uid 10001 app
WORKDIR /app
# the locked versions (make lock), hash-checked, before the sources: a code change reuses this layer
COPY requirements/gateway.txt requirements/
RUN pip install --no-cache-dir --require-hashes --no-deps -r requirements/gateway.txt
COPY pyproject.toml README.md ./
COPY services ./services
RUN pip install --no-cache-dir --no-deps --no-build-isolation .

USER app
ENV GATEWAY_HOST=0.0.0.0
EXPOSE 8001
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=5 \
    CMD curl -fsS http://127.0.0.1:8001/readyz || exit 1
CMD ["python", "-m", "services.vlm_gateway"]
